"""The embodiment mask of each extra camera, from what the reference camera knows of the hand.

Landmarks are detected in the reference camera only (the gripper frames and the CER are posed
there), so an extra camera's mask is made from the reference's results carried into it with the
extrinsics. Two ways were measured (tests/test_multicam.py's two-camera episode, second view 40°
round, 10 frames, ground truth from the renderer):

1. **The depth-region mask in that camera** (`ved_data.perception.masks.embodiment_mask`), with
   the reference's 3-D landmarks transformed into the camera and projected for their pixels. It
   grows over *this* camera's depth and colour, so it covers the sides of the hand and arm the
   reference never saw and traces the arm to where it leaves this view, and it keeps its own
   grasp-zone rule: the held object stays. Misses 0.7 % of the hand's pixels (all within 4 px of its
   outline), masks 4 % of the held object's pixels.
2. **The reference mask projected** (`projected_reference_mask`): the reference's masked pixels
   deprojected, moved into the camera, kept where this camera sees a surface at that depth,
   closed over the gaps. Alone it misses 13 % of the hand (the sides the reference never saw);
   added to (1) it halves (1)'s misses but masks 63 % of the held object: the reference's mask
   margin, seen from another side, lands on the object (the worse failure: it deletes task geometry).

So (1) is used, and (2) only where (1) finds nothing (no landmark of this view seeds the fill,
e.g. the hand hidden from this camera, or a frame whose reference mask was borrowed from its
neighbours because it has no landmarks). With a mask backend other than depth_region
(precomputed, SAM2) only (2) is made: those backends have no masks for extra cameras.

The extra camera's frame is the one nearest in time (within half a frame period): the hand may
have moved a little since the reference frame; the mask's dilation margin covers that.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ved_data import artifacts
from ved_data.capture import CaptureMeta, read_depth_raw
from ved_data.geometry.camera import CameraIntrinsics, deproject_depth, project_points
from ved_data.multicam.frames import CAMERA_MASKS_FILE, load_cameras
from ved_data.multicam.geometry import transform_points
from ved_data.perception.mask_codec import PackedMaskStore
from ved_data.perception.masks import MaskConfig, embodiment_mask

logger = logging.getLogger(__name__)

SCRATCH_FILE = "masks-{name}-scratch.bits"
DEPTH_REGION = "depth_region"  # MaskInfo.method of a mask grown from seeds (not a fallback)


@dataclass(frozen=True)
class CameraMaskConfig:
    """How the reference mask is carried into an extra camera."""

    depth_agreement_m: float = 0.03
    """A projected reference point marks a pixel only where this camera measures a surface within
    this of the point's depth (a few times the sensor noise at a metre, less than a hand's width)."""
    projection_closing_px: int = 5
    """Square kernel that closes the gaps between splatted points (a reference pixel covers a
    different footprint in another view) and adds a small margin."""


def camera_landmarks(landmarks_ref: np.ndarray, T_cam_ref: np.ndarray, intrinsics: CameraIntrinsics
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The reference's (21, 3) 3-D landmarks in an extra camera: (21, 2) pixels and (21, 3) points (NaN stays NaN)."""
    points = transform_points(T_cam_ref, np.asarray(landmarks_ref, dtype=np.float64))
    pixels, _ = project_points(np.where(np.isfinite(points), points, 0.0), intrinsics)
    pixels[~np.isfinite(points).all(axis=1)] = np.nan
    return pixels, points


def projected_reference_mask(ref_mask: np.ndarray, ref_depth_m: np.ndarray, ref_intrinsics: CameraIntrinsics,
                             T_cam_ref: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                             config: CameraMaskConfig = CameraMaskConfig()) -> np.ndarray:
    """(H, W) bool: the extra camera's pixels that show a point of the reference's embodiment mask."""
    mask = np.zeros(intrinsics.shape, dtype=bool)
    selected = ref_mask & (ref_depth_m > 0) & np.isfinite(ref_depth_m)
    if not selected.any():
        return mask
    points = transform_points(T_cam_ref, deproject_depth(ref_depth_m, ref_intrinsics)[selected])
    uv, z = project_points(points, intrinsics)
    u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    u, v, z = u[inside].astype(np.intp), v[inside].astype(np.intp), z[inside]
    seen = depth_m[v, u]
    agree = (seen > 0) & (np.abs(seen - z) <= config.depth_agreement_m)
    mask[v[agree], u[agree]] = True
    if config.projection_closing_px > 1 and mask.any():
        kernel = np.ones((config.projection_closing_px, config.projection_closing_px), np.uint8)
        mask = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
    return mask


def write_camera_masks(output: Path, ingest_dir: Path, meta: CaptureMeta, frames: dict, hands: dict,
                       mask_config: MaskConfig | None, config: CameraMaskConfig = CameraMaskConfig()) -> dict[str, int]:
    """Write `masks_<name>.bin` (one mask per reference row, empty where the camera has no partner)
    for every extra camera into `output`, from the reference masks already written there.

    `mask_config`: the depth-region mask's settings, or None when the recipe uses another backend
    (then only the projected reference mask is made). Returns counters per camera (how many
    frames took which mask).
    """
    ref_intrinsics = meta.camera.intrinsics()
    counts: Counter = Counter()
    for camera in load_cameras(ingest_dir, meta):
        intrinsics = camera.intrinsics
        T_cam_ref = np.linalg.inv(camera.T_ref_camera)
        K = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
        store = PackedMaskStore(output / SCRATCH_FILE.format(name=camera.name), len(frames["frame_index"]),
                                intrinsics.height, intrinsics.width)
        for row, ref_mask in enumerate(artifacts.iter_masks(output / artifacts.MASKS_FILE)):
            pair = camera.read(row)
            if pair is None:
                continue
            color, depth = pair
            mask = None
            landmarks = np.asarray(hands["landmarks_cam"][row], dtype=np.float64)
            if mask_config is not None and np.isfinite(landmarks).all(axis=1).any():
                pixels, points = camera_landmarks(landmarks, T_cam_ref, intrinsics)
                region, info = embodiment_mask(depth, pixels, points, K, mask_config, color=color)
                if info.method == DEPTH_REGION:
                    mask = region
                    counts[f"camera_{camera.name}_mask_depth_region"] += 1
            if mask is None:
                mask = np.zeros(intrinsics.shape, dtype=bool)
                if ref_mask.any():
                    index = int(frames["frame_index"][row])
                    ref_depth = read_depth_raw(Path(frames["depth_path"][row]), index).astype(np.float32) * np.float32(meta.depth_scale)
                    mask = projected_reference_mask(ref_mask, ref_depth, ref_intrinsics, T_cam_ref, depth, intrinsics, config)
                    counts[f"camera_{camera.name}_mask_projected"] += 1
            store[row] = mask
        store.write(output / CAMERA_MASKS_FILE.format(name=camera.name))
        areas = store.areas()
        counts[f"camera_{camera.name}_mask_px_mean"] = int(areas.sum() / max(1, int((areas > 0).sum())))
        store.close()
    return dict(counts)
