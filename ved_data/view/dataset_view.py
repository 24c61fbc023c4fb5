"""Log an exported ved-data LeRobot dataset episode to rerun, in 3D.

lerobot's own `lerobot-dataset-viz` shows images and vectors but no 3D, and a ved-data dataset's
point of being is its point cloud. This reads the dataset through `LeRobotDataset` (what a policy
would see, videos decoded) and logs per frame: the observation image under the dataset's
pinhole (intrinsics from `meta/ved_data.json`), the packed cloud unpacked (scene in its colours,
CER highlighted), the CER pose as axes, the next 20 actions as a strip, phase, recovery
eligibility and width.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from ved_data.errors import VedError
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, unpack_cloud
from ved_data.geometry.rotations import make_pose, rotation_from_6d
from ved_data.view import entities as E

logger = logging.getLogger(__name__)

PROVENANCE_FILE = Path("meta") / "ved_data.json"
INFO_FILE = Path("meta") / "info.json"
IMAGE_PREFIX = "observation.images."
LOCAL_REPO_ID = "local/ved-data"


@dataclass(frozen=True)
class DatasetEpisode:
    """What was logged: the dataset, the episode index and its number of frames."""

    path: Path
    episode_index: int
    frames: int


def read_provenance(dataset: Path) -> dict:
    """`meta/ved_data.json` (intrinsics, crop, counts); a clear error for a non-ved-data dataset."""
    path = Path(dataset) / PROVENANCE_FILE
    if not (Path(dataset) / INFO_FILE).is_file():
        raise VedError(f"{dataset}: not a LeRobot dataset (no {INFO_FILE})")
    if not path.is_file():
        raise VedError(f"{dataset}: no {PROVENANCE_FILE}; only ved-data exports can be viewed in 3D")
    return json.loads(path.read_text())


def dataset_name(dataset: Path) -> str:
    """A short name for the dataset: its repo id's last part (the folder is just `dataset/`)."""
    try:
        repo_id = read_provenance(dataset).get("counts", {}).get("repo_id")
    except VedError:
        repo_id = None
    return str(repo_id).split("/")[-1] if repo_id else Path(dataset).resolve().name


def pose_from_vector(vector: np.ndarray) -> np.ndarray:
    """(9,) `[x, y, z, r00, r10, r20, r01, r11, r21]` → (4, 4) `T_cam_gripper` (docs/conventions.md)."""
    if vector.shape[-1] < 9:
        raise ValueError(f"a pose vector needs 9 values, got {vector.shape}")
    vector = np.asarray(vector, dtype=np.float64)
    return make_pose(rotation_from_6d(vector[3:9]), vector[:3])


def _image_hwc(image) -> np.ndarray:
    """A LeRobot image tensor (3, H, W) float in [0, 1] → (H, W, 3) uint8."""
    array = image.numpy() if hasattr(image, "numpy") else np.asarray(image)
    return np.clip(np.rint(np.moveaxis(array, 0, -1) * 255.0), 0, 255).astype(np.uint8)


def log_dataset_episode(rec: rr.RecordingStream, dataset: Path, episode_index: int = 0) -> DatasetEpisode:
    """Log every frame of one episode of a ved-data LeRobot dataset to `rec`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ved_data.export.lerobot_reading import install

    install()

    dataset = Path(dataset)
    provenance = read_provenance(dataset)
    repo_id = provenance.get("counts", {}).get("repo_id") or LOCAL_REPO_ID
    total = int(json.loads((dataset / INFO_FILE).read_text())["total_episodes"])
    if not 0 <= episode_index < total:
        raise VedError(f"{dataset}: no episode {episode_index}; the dataset has episodes 0..{total - 1}")
    lerobot = LeRobotDataset(repo_id, root=dataset, episodes=[episode_index])
    camera = provenance["camera"]
    K = np.array([[camera["fx"], 0.0, camera["cx"]], [0.0, camera["fy"], camera["cy"]], [0.0, 0.0, 1.0]])
    rec.log(E.WORLD, rr.ViewCoordinates.RDF, static=True)
    rec.log(E.CAMERA, rr.Pinhole(image_from_camera=K, resolution=[camera["width"], camera["height"]], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1), static=True)
    crop = provenance.get("workspace_crop")
    if crop:
        lo, hi = np.asarray(crop["min"]), np.asarray(crop["max"])
        rec.log(E.WORKSPACE_BOX, rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[E.WORKSPACE_COLOR], radii=E.LINE_RADIUS_M, fill_mode=rr.components.FillMode.MajorWireframe), static=True)
    rec.log(E.PHASE_PLOT, rr.SeriesLines(names="phase (0 approach … 4 retreat)", colors=[E.PHASE_COLOR]), static=True)
    rec.log(E.RECOVERY_PLOT, rr.SeriesLines(names="recovery eligible", colors=[E.RECOVERY_COLOR]), static=True)
    rec.log(E.WIDTH_FILTERED_PLOT, rr.SeriesLines(names="CER width (m)", colors=[E.TRAJECTORY_FILTERED_COLOR]), static=True)
    image_keys = [k for k in lerobot.meta.features if k.startswith(IMAGE_PREFIX)]
    items = [lerobot[i] for i in range(len(lerobot))]
    actions = np.stack([item["action"].numpy() for item in items])
    poses = np.stack([item["cer.pose"].numpy() for item in items])
    rec.log(E.TRAJECTORY_FILTERED, rr.LineStrips3D([poses[:, :3]], colors=E.TRAJECTORY_FILTERED_COLOR, radii=E.LINE_RADIUS_M), static=True)
    for i, item in enumerate(items):
        rec.set_time(E.FRAME_TIMELINE, sequence=int(item["frame_index"]))
        rec.set_time(E.TIME_TIMELINE, duration=float(item["timestamp"]))
        for key in image_keys:
            entity = E.RGB if key == image_keys[0] else f"{E.CAMERA}/{key.removeprefix(IMAGE_PREFIX)}"
            rec.log(entity, rr.Image(_image_hwc(item[key]), draw_order=E.IMAGE_DRAW_ORDER).compress(jpeg_quality=E.JPEG_QUALITY))
        points, labels = unpack_cloud(item["point_cloud"].numpy(), item["point_cloud_label"].numpy())
        scene = points[labels == LABEL_SCENE]
        rec.log(E.SCENE_CLOUD, rr.Points3D(scene[:, :3], colors=E.to_rgb8(scene[:, 3:]), radii=E.CLOUD_POINT_RADIUS_M))
        rec.log(E.CER_CLOUD, rr.Points3D(points[labels == LABEL_CER, :3], colors=E.CER_COLOR, radii=E.CER_POINT_RADIUS_M))
        rec.log(E.CER_POSE, rr.Transform3D(translation=poses[i, :3], mat3x3=pose_from_vector(poses[i])[:3, :3]), rr.TransformAxes3D(axis_length=E.GRIPPER_AXIS_LENGTH_M))
        chunk = actions[i : i + E.CHUNK_LENGTH, :3]
        rec.log(E.ACTION_CHUNK, rr.LineStrips3D([chunk], colors=E.ACTION_CHUNK_COLOR, radii=E.LINE_RADIUS_M), rr.Points3D(chunk, radii=E.LANDMARK_RADIUS_M, colors=E.ACTION_CHUNK_COLOR))
        rec.log(E.PHASE_PLOT, rr.Scalars(float(item["phase"].reshape(-1)[0])))
        rec.log(E.RECOVERY_PLOT, rr.Scalars(float(item["recovery_eligible"].reshape(-1)[0])))
        rec.log(E.WIDTH_FILTERED_PLOT, rr.Scalars(float(item["cer.width"].reshape(-1)[0])))
    logger.info("logged %s episode %d: %d frames", dataset, episode_index, len(items))
    return DatasetEpisode(dataset, episode_index, len(items))
