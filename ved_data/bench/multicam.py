"""`ved-data bench multicam`: several cameras fused, on the rendered two-camera episode.

Figures (docs/readers.md, "Several cameras"):

- the second camera's embodiment mask against the renderer's ground truth, for the mask the stage
  makes (the depth-region mask with the reference's landmarks, the projected reference mask where
  that finds nothing) and for the two alternatives (the projected reference mask alone, the union):
  hand pixels missed, non-hand pixels masked, held-object pixels masked;
- what the second camera adds: scene points the reference cannot see (out of its view, or hidden
  behind nearer surfaces), and how far the fused cloud's nearest point is from them;
- cost per frame: the one-camera frame path, the fused path with one and with two cameras (640x480:
  the example's frame and a copy of it moved 5 cm, as fusion's cost does not depend on the content),
  and the masks and canonical stages' seconds per frame with and without the second camera.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ved_data import artifacts
from ved_data.capture import open_episode, read_color, read_depth_raw
from ved_data.geometry.camera import deproject_depth, project_points
from ved_data.geometry.pointcloud import canonical_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.multicam.fusion import CameraView, fused_scene_cloud
from ved_data.multicam.geometry import transform_points
from ved_data.multicam.masks import camera_landmarks, projected_reference_mask
from ved_data.perception.masks import MaskConfig, embodiment_mask
from ved_data.recipe import load_recipe

logger = logging.getLogger(__name__)

STAGES = ["ingest", "hands", "masks", "frames", "actions", "canonical"]
TIMING_REPEATS = 7
#: A second-view point counts as hidden from the reference when the reference sees a surface this much nearer.
HIDDEN_MARGIN_VOXELS = 4
SHIFTED_COPY_M = 0.05
EXAMPLE_EPISODE = Path(__file__).resolve().parents[2] / "examples" / "raw" / "episode_000"


def _best_ms(run: Callable[[], Any], repeats: int = TIMING_REPEATS) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1000.0 * min(times)


def _stage_seconds(report, stage: str) -> float:
    return next(o.seconds for o in report.episodes[0].outcomes if o.stage == stage)


def mask_figures(folder: Path, masks_dir: Path, hands_dir: Path, rows: list[int], workspace: WorkspaceBox) -> dict[str, Any]:
    """The second view's masks (stage's, projected alone, union) against the renderer's ground truth."""
    from ved_data.synth import load_masks, load_pixel_truth

    episode = open_episode(folder)
    camera = episode.extra_cameras[0]
    T = np.asarray(camera.meta.T_ref_camera)
    T_cam_ref = np.linalg.inv(T)
    intrinsics, ref = camera.meta.camera.intrinsics(), episode.intrinsics
    K = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    truth = load_masks(folder / "cameras" / camera.name)
    held = load_pixel_truth(folder / "cameras" / camera.name)["object_mask"]
    stage_masks = artifacts.load_masks(masks_dir / f"masks_{camera.name}.bin")
    ref_masks = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE)
    hands = artifacts.load_table(hands_dir / artifacts.LANDMARKS_TABLE)
    totals: dict[str, dict[str, int]] = {}
    hand_px = held_px = 0
    for row in rows:
        depth = read_depth_raw(camera.depth_paths[row]).astype(np.float32) * np.float32(camera.meta.depth_scale)
        points = transform_points(T, deproject_depth(depth, intrinsics).reshape(-1, 3))
        in_cloud = workspace.contains(points).reshape(depth.shape) & (depth > 0)
        projected = projected_reference_mask(ref_masks[row], episode.read_depth_m(row), ref, T_cam_ref, depth, intrinsics)
        pixels, landmarks = camera_landmarks(hands["landmarks_cam"][row], T_cam_ref, intrinsics)
        region = embodiment_mask(depth, pixels, landmarks, K, MaskConfig(), color=read_color(camera.color_paths[row]))[0]
        hand = truth[row] & in_cloud
        hand_px += int(hand.sum())
        held_px += int(held[row].sum())
        for name, mask in (("stage", stage_masks[row]), ("depth_region", region), ("projected", projected),
                           ("union", region | projected)):
            entry = totals.setdefault(name, {"missed": 0, "non_hand": 0, "held": 0})
            entry["missed"] += int((hand & ~mask).sum())
            entry["non_hand"] += int((mask & ~truth[row] & in_cloud).sum())
            entry["held"] += int((held[row] & mask).sum())
    figures: dict[str, Any] = {"mask_frames": len(rows), "hand_px": hand_px, "held_object_px": held_px}
    for name, entry in totals.items():
        figures[f"mask_{name}_hand_missed_pct"] = 100.0 * entry["missed"] / max(1, hand_px)
        figures[f"mask_{name}_non_hand_px"] = entry["non_hand"]
        figures[f"mask_{name}_held_object_masked_pct"] = 100.0 * entry["held"] / max(1, held_px)
    return figures


def added_points_figures(folder: Path, masks_dir: Path, canonical_dir: Path, workspace: WorkspaceBox,
                         voxel: float) -> dict[str, Any]:
    """How many scene points only the second camera sees, and how far the fused cloud is from them."""
    from scipy.spatial import cKDTree

    from ved_data.synth import load_masks

    episode = open_episode(folder)
    camera = episode.extra_cameras[0]
    T = np.asarray(camera.meta.T_ref_camera)
    intrinsics, ref = camera.meta.camera.intrinsics(), episode.intrinsics
    truth = load_masks(folder / "cameras" / camera.name)
    side_masks = artifacts.load_masks(masks_dir / f"masks_{camera.name}.bin")
    ref_masks = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE)
    clouds = artifacts.CloudSequence(canonical_dir / artifacts.CLOUDS_FILE)
    counts, worst, from_second = [], 0.0, []
    for k in range(len(clouds)):
        row = int(clouds.frame_index[k])
        points, labels = clouds[k]
        fused = points[labels == 1, :3].astype(np.float64)
        depth = read_depth_raw(camera.depth_paths[row]).astype(np.float32) * np.float32(camera.meta.depth_scale)
        keep = (depth > 0) & ~side_masks[row] & ~truth[row]
        seen = transform_points(T, deproject_depth(depth, intrinsics)[keep])
        seen = seen[workspace.contains(seen)]
        uv, z = project_points(seen, ref)
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = np.isfinite(u) & (u >= 0) & (u < ref.width) & (v >= 0) & (v < ref.height)
        hidden = np.zeros(len(seen), dtype=bool)
        ref_depth = episode.read_depth_m(row)
        nearer = ref_depth[v[inside].astype(int), u[inside].astype(int)]
        hidden[np.flatnonzero(inside)] = (nearer > 0) & (nearer < z[inside] - HIDDEN_MARGIN_VOXELS * voxel)
        only = seen[~inside | hidden]
        if not len(only):
            continue
        counts.append(len(only))
        worst = max(worst, float(cKDTree(fused).query(only)[0].max()))
        own, _ = canonical_scene_cloud(read_color(episode.color_paths[row]), ref_depth, ref, ref_masks[row], workspace, voxel)
        from_second.append(float((cKDTree(own).query(only)[0] > 2 * voxel).mean()))
    return {
        "second_camera_only_points_per_frame": float(np.mean(counts)) if counts else 0.0,
        "second_camera_only_points_worst_fused_distance_mm": 1000.0 * worst,
        "second_camera_only_points_far_from_reference_cloud": float(np.mean(from_second)) if from_second else 0.0,
    }


def cost_figures(workspace: WorkspaceBox, voxel: float) -> dict[str, Any]:
    """ms per 640x480 frame: the one-camera frame path, the fused path with one and with two cameras."""
    episode = open_episode(EXAMPLE_EPISODE)
    color, depth, intrinsics = episode.read_color(5), episode.read_depth_m(5), episode.intrinsics
    mask = np.zeros(depth.shape, dtype=bool)
    shifted = np.eye(4)
    shifted[0, 3] = SHIFTED_COPY_M
    one = CameraView(color, depth, intrinsics, mask, np.eye(4))
    two = CameraView(color, depth, intrinsics, mask, shifted)
    return {
        "frame_path_one_camera_ms": _best_ms(lambda: canonical_scene_cloud(color, depth, intrinsics, mask, workspace, voxel)),
        "fused_path_one_camera_ms": _best_ms(lambda: fused_scene_cloud([one], workspace, voxel)),
        "fused_path_two_cameras_ms": _best_ms(lambda: fused_scene_cloud([one, two], workspace, voxel)),
    }


def bench_multicam() -> dict[str, Any]:
    """All figures of `ved-data bench multicam` (renders the two-camera episode once, then cached)."""
    from ved_data.bench.synthetic import run_stages
    from ved_data.synth.multiview import write_two_camera_episode

    recipe = load_recipe("pour_balls")
    workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
    voxel = recipe.cloud.voxel_size
    root = Path(tempfile.mkdtemp(prefix="ved-bench-multicam-"))
    try:
        folder = write_two_camera_episode(root / "two" / "two_000")
        alone = root / "one" / "one_000"
        shutil.copytree(folder, alone, ignore=shutil.ignore_patterns("cameras"))
        meta = json.loads((alone / "capture.json").read_text())
        meta.pop("cameras")
        (alone / "capture.json").write_text(json.dumps(meta))
        fused = run_stages([folder], root / "ws-two", STAGES)
        single = run_stages([alone], root / "ws-one", STAGES)
        for report in (fused, single):
            failed = report.episodes[0].failed
            if failed is not None:
                raise RuntimeError(f"bench multicam: {report.episodes[0].episode} failed at {failed.stage}: {failed.reason}")
        outcome = {o.stage: o for o in fused.episodes[0].outcomes}
        frames = len(open_episode(folder).color_paths)
        kept = artifacts.CloudSequence(outcome["canonical"].path / artifacts.CLOUDS_FILE).frame_index
        figures: dict[str, Any] = {"frames": frames, "width": open_episode(folder).meta.camera.width}
        figures |= mask_figures(folder, outcome["masks"].path, outcome["hands"].path, [int(r) for r in kept], workspace)
        figures |= added_points_figures(folder, outcome["masks"].path, outcome["canonical"].path, workspace, voxel)
        for stage in ("masks", "canonical"):
            figures[f"{stage}_stage_ms_per_frame_two_cameras"] = 1000.0 * _stage_seconds(fused, stage) / frames
            figures[f"{stage}_stage_ms_per_frame_one_camera"] = 1000.0 * _stage_seconds(single, stage) / frames
        figures |= cost_figures(workspace, voxel)
        return figures
    finally:
        shutil.rmtree(root, ignore_errors=True)
