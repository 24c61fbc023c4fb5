"""Write a synthetic episode in the raw capture format, plus its ground-truth sidecar.

Why its own writer: the synthetic episodes must look to the pipeline exactly like a real
capture (capture.json, color/, depth/), while the ground truth lives beside them in
`ground_truth/`, which the pipeline never reads. Every file is written deterministically
(fixed PNG/JPEG settings, zip entries with a fixed timestamp), so re-running a generator
reproduces the bytes.

Layout of one episode folder:
    capture.json
    color/000000.png|jpg   8-bit RGB
    depth/000000.png       uint16, depth / DEPTH_SCALE, 0 = no reading
    ground_truth/ground_truth.npz, ground_truth/masks.npz, ground_truth/README.txt
"""

from __future__ import annotations

import io
import json
import logging
import zipfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ved_data.synth.episode import PHASE_NAMES, SynthEpisode, SynthEpisodeConfig, render_episode

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
DEPTH_SCALE = 0.001
"""Metres per depth unit on disk (depth PNGs are millimetres)."""
CAPTURE_FILE = "capture.json"
COLOR_DIR = "color"
DEPTH_DIR = "depth"
GROUND_TRUTH_DIR = "ground_truth"
GROUND_TRUTH_FILE = "ground_truth.npz"
MASKS_FILE = "masks.npz"
PIXELS_FILE = "pixels.npz"
GROUND_TRUTH_README = "README.txt"
FRAME_NAME = "{:06d}.{}"
PNG_COMPRESSION = 9
JPEG_QUALITY = 95
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)

GROUND_TRUTH_README_TEXT = """\
Ground truth of a synthetic episode (ved_data.synth). The pipeline never reads this folder.
Camera frame = OpenCV (x right, y down, z forward), metres, float32; T frames.

ground_truth.npz
  keypoints_cam        (T,21,3) joint centres, MediaPipe order; fingertips (4,8,12,16,20) are
                       the fingers' end points on the surface, other joints lie 6-20 mm inside.
  keypoints_2d         (T,21,2) pixel (u, v) projections of keypoints_cam.
  visible              (T,21)   keypoint's own surface seen within 2 px of its projection
                       (nothing more than 1 cm in front of it: not hidden by fingers/objects).
  tip_surface_cam      (T,2,3)  thumb-tip, index-tip SURFACE points: first point where the camera
                       ray through the centre of the fingertip's end sphere meets that finger's
                       own surface (other fingers, palm, objects ignored) - what depth lifting
                       of a fingertip landmark yields when nothing else hides it.
  tip_surface_visible  (T,2)    the depth image shows that point (within 5 mm), i.e. it is not
                       hidden by another finger or the object.
  fingertip_centre_cam (T,2,3)  centres of the thumb/index end spheres (pads ~7-10 mm behind).
  T_cam_gripper        (T,4,4)  docs/conventions.md gripper frame built from tip_surface_cam
                       (origin = their midpoint) and the palm centre of keypoints 0,5,9,13,17.
  gripper_width        (T,)     |index tip surface - thumb tip surface| (m).
  phase                (T,)     int8: 0 approach, 1 grasp, 2 transport, 3 release, 4 retreat.
  T_cam_object         (T,4,4)  pose of the grasped object's centre; object_size (3,) extents,
                       object_kind (box|cylinder).
  T_world_cam          (4,4)    world = table top z=0, +z up.
  timestamps (T,) s; hand_side str; camera_K (3,3).
masks.npz
  mask_packed          np.packbits of the (T,H,W) bool embodiment mask (hand + forearm),
                       flattened in C order; mask_shape = (T,H,W).
                       Unpack: np.unpackbits(mask_packed)[:prod(mask_shape)].reshape(mask_shape)
"""

PIXELS_README_TEXT = """\
pixels.npz (per-pixel ground truth beyond the embodiment mask; same packing as masks.npz,
  every array (T,H,W) bool, shape in `shape`)
  object_mask_packed   pixels that show the grasped object with nothing in front of it.
  forearm_mask_packed  the forearm part of the embodiment mask: hand-surface points 2 cm or more
                       from the wrist along the forearm (the rest of the mask is the hand).
  invalid_depth_packed a surface is there (clean render) but the depth image has no reading:
                       sensor holes, stereo shadows, the bands of the hard conditions.
  flying_depth_packed  the depth image has a reading off the true surface by more than
                       max(1 cm, 4 sigma of the sensor noise at that depth): flying / mixed pixels.
  conditions           names of the hard conditions the episode was rendered with
                       (ved_data.synth.conditions; empty = a plain episode).
"""


def save_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed equivalent whose bytes depend on the arrays only (fixed zip times)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buffer.getvalue(), compresslevel=9)


def capture_dict(episode: SynthEpisode) -> dict:
    """The capture.json content of an episode."""
    return {
        "schema_version": SCHEMA_VERSION,
        "camera": {name: getattr(episode.camera, name) for name in ("width", "height", "fx", "fy", "cx", "cy", "distortion")},
        "depth_scale": DEPTH_SCALE,
        "depth_registered_to_color": True,
        "fps": float(episode.config.fps),
        "T_base_camera": None,
        "timestamps": [round(float(t), 6) for t in episode.timestamps],
    }


def depth_to_units(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float metres → uint16 depth units (0 stays 0 = no reading)."""
    units = np.round(depth_m.astype(np.float64) / DEPTH_SCALE)
    return np.clip(np.where(depth_m > 0, units, 0), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def write_episode(episode: SynthEpisode, folder: Path, color_format: str = "png",
                  jpeg_quality: int = JPEG_QUALITY, pixel_truth: bool | None = None) -> None:
    """Write `episode` into `folder` (created) in the raw capture format + ground truth.

    color_format: "png" (lossless) or "jpg" (JPEG at jpeg_quality ≥ 90, for size budgets).
    pixel_truth: also write ground_truth/pixels.npz (held-object mask, forearm part, invalid and
    flying depth). None = only when the episode has a hard condition on, so that plain episodes
    (the bundled example) keep exactly the files they always had.
    """
    if not 90 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be in [90, 100], got {jpeg_quality}")
    if color_format not in ("png", "jpg"):
        raise ValueError(f"color_format must be 'png' or 'jpg', got {color_format!r}")
    folder = Path(folder)
    for sub in (COLOR_DIR, DEPTH_DIR, GROUND_TRUTH_DIR):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    (folder / CAPTURE_FILE).write_text(json.dumps(capture_dict(episode), indent=2) + "\n")

    params = [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION] if color_format == "png" else [
        cv2.IMWRITE_JPEG_QUALITY, jpeg_quality, cv2.IMWRITE_JPEG_OPTIMIZE, 1]
    for t in range(episode.n_frames):
        ok, buf = cv2.imencode(f".{color_format}", episode.color[t][:, :, ::-1], params)
        ok2, dbuf = cv2.imencode(".png", depth_to_units(episode.depth_m[t]), [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
        if not (ok and ok2):
            raise ValueError(f"{folder}: frame {t}: image encoding failed")
        (folder / COLOR_DIR / FRAME_NAME.format(t, color_format)).write_bytes(buf.tobytes())
        (folder / DEPTH_DIR / FRAME_NAME.format(t, "png")).write_bytes(dbuf.tobytes())

    cam = episode.camera
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=np.float32)
    gt = {
        "keypoints_cam": episode.keypoints_cam,
        "keypoints_2d": episode.keypoints_2d,
        "visible": episode.visible,
        "tip_surface_cam": episode.tip_surface_cam,
        "tip_surface_visible": episode.tip_surface_visible,
        "fingertip_centre_cam": episode.fingertip_centre_cam,
        "T_cam_gripper": episode.T_cam_gripper,
        "gripper_width": episode.gripper_width,
        "phase": episode.phase.astype(np.int8),
        "phase_names": np.array(PHASE_NAMES),
        "T_cam_object": episode.T_cam_object,
        "object_size": episode.object_size,
        "object_kind": np.array(episode.object_kind),
        "T_world_cam": episode.T_world_cam,
        "timestamps": episode.timestamps.astype(np.float64),
        "hand_side": np.array(episode.hand_side),
        "camera_K": K,
        "seed": np.array(episode.config.seed),
    }
    gt_dir = folder / GROUND_TRUTH_DIR
    save_npz_deterministic(gt_dir / GROUND_TRUTH_FILE, gt)
    save_npz_deterministic(gt_dir / MASKS_FILE, {
        "mask_packed": np.packbits(episode.mask.reshape(-1)),
        "mask_shape": np.array(episode.mask.shape, dtype=np.int64),
    })
    readme = GROUND_TRUTH_README_TEXT
    if pixel_truth or (pixel_truth is None and episode.config.conditions.any):
        save_npz_deterministic(gt_dir / PIXELS_FILE, {
            **{f"{name}_packed": np.packbits(getattr(episode, name).reshape(-1))
               for name in ("object_mask", "forearm_mask", "invalid_depth", "flying_depth")},
            "shape": np.array(episode.mask.shape, dtype=np.int64),
            "conditions": np.array(episode.config.conditions.active, dtype=str),
        })
        readme += PIXELS_README_TEXT
    (gt_dir / GROUND_TRUTH_README).write_text(readme)
    logger.info("wrote %d frames to %s", episode.n_frames, folder)


def load_masks(folder: Path) -> np.ndarray:
    """(T, H, W) bool embodiment masks of an episode folder written by write_episode."""
    with np.load(Path(folder) / GROUND_TRUTH_DIR / MASKS_FILE) as data:
        shape = tuple(int(s) for s in data["mask_shape"])
        return np.unpackbits(data["mask_packed"])[: int(np.prod(shape))].reshape(shape).astype(bool)


def load_pixel_truth(folder: Path) -> dict[str, np.ndarray] | None:
    """The per-pixel ground truth of pixels.npz as (T, H, W) bool arrays keyed object_mask,
    forearm_mask, invalid_depth, flying_depth, plus `conditions` (tuple of names); None when the
    episode has no pixels.npz (plain episodes written without pixel_truth)."""
    path = Path(folder) / GROUND_TRUTH_DIR / PIXELS_FILE
    if not path.is_file():
        return None
    with np.load(path) as data:
        shape = tuple(int(s) for s in data["shape"])
        count = int(np.prod(shape))
        out: dict = {name[: -len("_packed")]: np.unpackbits(data[name], count=count).astype(bool).reshape(shape)
                     for name in data.files if name.endswith("_packed")}
        out["conditions"] = tuple(str(c) for c in data["conditions"])
    return out


EPISODE_DIR = "episode_{:03d}"
DATASET_DISTANCE_RANGE = (0.4, 1.0)
"""Hand distances a benchmark dataset covers."""
DATASET_DISTANCE_WINDOW = 0.12
"""Each episode keeps its hand within a window this wide inside DATASET_DISTANCE_RANGE."""


def dataset_episode_config(base_config: SynthEpisodeConfig, seed: int, index: int) -> SynthEpisodeConfig:
    """The config of episode `index` of a benchmark dataset: varied distance, occlusion, noise."""
    rng = np.random.default_rng([seed, index])
    lo, hi = DATASET_DISTANCE_RANGE
    centre = rng.uniform(lo + DATASET_DISTANCE_WINDOW / 2, hi - DATASET_DISTANCE_WINDOW / 2)
    return replace(
        base_config,
        seed=int(rng.integers(0, 2**31 - 1)),
        distance_range=(centre - DATASET_DISTANCE_WINDOW / 2, centre + DATASET_DISTANCE_WINDOW / 2),
        occlusion=bool(rng.random() < 0.5),
        depth_noise=bool(rng.random() < 0.5),
    )


def generate_dataset(root: Path, n_episodes: int, base_config: SynthEpisodeConfig, seed: int,
                     color_format: str = "png") -> list[Path]:
    """Render and write `n_episodes` varied episodes under root/episode_XXX; returns their folders.

    Poses, objects and camera come from each episode's own seed; distances span 0.4–1.0 m;
    about half the episodes have the object occluding the hand and half have depth noise.
    """
    root = Path(root)
    folders = []
    for i in range(n_episodes):
        config = dataset_episode_config(base_config, seed, i)
        folder = root / EPISODE_DIR.format(i)
        write_episode(render_episode(config), folder, color_format)
        folders.append(folder)
    return folders
