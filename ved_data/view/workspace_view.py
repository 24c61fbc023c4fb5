"""Log one episode's stage artifacts to a rerun recording, frame by frame.

What a person checks after a run, stage by stage, on one `frame` timeline (plus `time` from the
capture timestamps):

- ingest: the RGB and depth images, under a pinhole at the camera-frame origin
- hands: the 2D landmarks and skeleton over the image, the 3D landmarks in the scene
- masks: the embodiment mask over the image, and the pixels it removes deprojected in 3D
- frames: the gripper frame as axes with its width, the raw trajectory of its origin
- actions: the filtered trajectory, the CER pose, the next 20 action positions, phase, recovery
- canonical: the scene cloud, the CER cloud (highlighted), the canonical RGB view

Frames where a stage has nothing (no hand, untracked) get a `Clear`, so the viewer never shows a
previous frame's landmarks as if they belonged to this one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr

from ved_data import artifacts
from ved_data.api import load_state
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.errors import VedError
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.pointcloud import rgbd_to_points
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.perception.landmarks import FrameFlag as HandFlag
from ved_data.retarget.gripper_frame import FrameFlag as GripperFlag
from ved_data.retarget.phases import Phase
from ved_data.stages import STAGE_NAMES
from ved_data.stages.base import RunOptions
from ved_data.view import entities as E
from ved_data.view.resolve import StageArtifact, resolve_episode_artifacts
from ved_data.workspace import Workspace

logger = logging.getLogger(__name__)

VIEWABLE_STAGES = tuple(name for name in STAGE_NAMES if name != "export")


@dataclass
class EpisodeArtifacts:
    """The loaded artifacts of one episode (only those of the requested stages, plus ingest)."""

    episode: str
    meta: CaptureMeta
    frames: dict[str, np.ndarray]
    workspace_box: WorkspaceBox
    landmarks: dict[str, np.ndarray] | None = None
    masks: np.ndarray | None = None
    gripper: dict[str, np.ndarray] | None = None
    actions: dict[str, np.ndarray] | None = None
    clouds: artifacts.CloudSequence | None = None
    views: artifacts.ViewSequence | None = None
    stale: list[str] = field(default_factory=list)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.meta.camera.intrinsics()

    @property
    def num_frames(self) -> int:
        return len(self.frames["frame_index"])


def check_stages(stages: Sequence[str] | None) -> tuple[str, ...]:
    """The stages to show (all viewable ones when None); a clear error on an unknown name."""
    if not stages:
        return VIEWABLE_STAGES
    unknown = [s for s in stages if s not in VIEWABLE_STAGES]
    if unknown:
        raise VedError(f"cannot view stage(s) {', '.join(unknown)}; choose from {', '.join(VIEWABLE_STAGES)}")
    return tuple(s for s in VIEWABLE_STAGES if s in stages)


def load_episode_artifacts(
    workspace: Path, episode: str, stages: Sequence[str], options: RunOptions | None = None
) -> EpisodeArtifacts:
    """Load the current artifact of each requested stage (ingest always: it holds the frames)."""
    resolved = resolve_episode_artifacts(workspace, episode, options)
    if "ingest" not in resolved:
        raise VedError(f"{workspace}: episode {episode} has no ingest artifact; run `ved-data ingest` first")

    def folder(stage: str) -> Path | None:
        artifact: StageArtifact | None = resolved.get(stage) if stage in stages else None
        if artifact is None and stage in stages:
            logger.warning("%s: stage %s has no artifact; it is left out of the view", episode, stage)
        return artifact.path if artifact is not None else None

    ingest = resolved["ingest"].path
    state = load_state(Workspace(Path(workspace)))
    loaded = EpisodeArtifacts(
        episode=episode,
        meta=CaptureMeta.model_validate_json((ingest / artifacts.CAPTURE_COPY).read_text()),
        frames=artifacts.load_table(ingest / artifacts.FRAMES_TABLE),
        workspace_box=WorkspaceBox(tuple(state.recipe.workspace.min), tuple(state.recipe.workspace.max)),
        stale=[a.stage for a in resolved.values() if not a.current and a.stage in stages],
    )
    if (path := folder("hands")) is not None:
        loaded.landmarks = artifacts.load_table(path / artifacts.LANDMARKS_TABLE)
    if (path := folder("masks")) is not None:
        loaded.masks = artifacts.load_masks(path / artifacts.MASKS_FILE)
    if (path := folder("frames")) is not None:
        loaded.gripper = artifacts.load_table(path / artifacts.GRIPPER_TABLE)
    if (path := folder("actions")) is not None:
        loaded.actions = artifacts.load_table(path / artifacts.ACTIONS_TABLE)
    if (path := folder("canonical")) is not None:
        loaded.clouds = artifacts.CloudSequence(path / artifacts.CLOUDS_FILE)
        views = path / artifacts.VIEWS_FILE
        if views.is_dir():
            loaded.views = artifacts.ViewSequence(views)
    return loaded


def contiguous_runs(rows: np.ndarray) -> list[np.ndarray]:
    """Split sorted row indices (K,) into runs of consecutive values (a gap breaks a strip)."""
    if len(rows) == 0:
        return []
    return np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)


def log_static(rec: rr.RecordingStream, data: EpisodeArtifacts) -> None:
    """Camera, coordinate system, workspace box, annotation classes and whole-episode trajectories."""
    K = data.intrinsics
    rec.log(E.WORLD, rr.ViewCoordinates.RDF, static=True)
    rec.log(
        E.CAMERA,
        rr.Pinhole(image_from_camera=K.matrix, resolution=[K.width, K.height], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.1),
        static=True,
    )
    rec.log(  # on the mask's parent: the viewer looks annotation contexts up among the ancestors
        E.MASK_CLASSES,
        rr.AnnotationContext([(0, "background", (0, 0, 0, 0)), (E.MASK_CLASS_ID, "embodiment", E.MASK_RGBA)]),
        static=True,
    )
    box = data.workspace_box
    rec.log(
        E.WORKSPACE_BOX,
        rr.Boxes3D(mins=[box.min], sizes=[box.max_array - box.min_array], colors=[E.WORKSPACE_COLOR], radii=E.LINE_RADIUS_M, fill_mode=rr.components.FillMode.MajorWireframe),
        static=True,
    )
    rec.log(E.PHASE_PLOT, rr.SeriesLines(names="phase (0 approach … 4 retreat)", colors=[E.PHASE_COLOR]), static=True)
    rec.log(E.RECOVERY_PLOT, rr.SeriesLines(names="recovery eligible", colors=[E.RECOVERY_COLOR]), static=True)
    rec.log(E.WIDTH_RAW_PLOT, rr.SeriesLines(names="raw width (m)", colors=[E.TRAJECTORY_RAW_COLOR]), static=True)
    rec.log(E.WIDTH_FILTERED_PLOT, rr.SeriesLines(names="filtered width (m)", colors=[E.TRAJECTORY_FILTERED_COLOR]), static=True)
    if data.gripper is not None:
        origins = data.gripper["T_cam_gripper"][:, :3, 3]
        strips = [origins[run] for run in contiguous_runs(np.flatnonzero(data.gripper["valid"]))]
        rec.log(E.TRAJECTORY_RAW, rr.LineStrips3D(strips, colors=E.TRAJECTORY_RAW_COLOR, radii=E.LINE_RADIUS_M), static=True)
    if data.actions is not None:
        kept = data.actions["kept"]
        origins = data.actions["pose"][:, :3, 3]
        segments = data.actions["segment"]
        strips = [origins[(segments == s) & kept] for s in np.unique(segments[kept])]
        rec.log(E.TRAJECTORY_FILTERED, rr.LineStrips3D(strips, colors=E.TRAJECTORY_FILTERED_COLOR, radii=E.LINE_RADIUS_M), static=True)


def log_images(rec: rr.RecordingStream, color: np.ndarray, depth_raw: np.ndarray, depth_scale: float) -> None:
    """RGB (JPEG-compressed) and depth (raw uint16 with its scale) under the pinhole."""
    rec.log(E.RGB, rr.Image(color, draw_order=E.IMAGE_DRAW_ORDER).compress(jpeg_quality=E.JPEG_QUALITY))
    rec.log(E.DEPTH, rr.DepthImage(depth_raw, meter=1.0 / depth_scale))


def log_hand(rec: rr.RecordingStream, landmarks: dict[str, np.ndarray], row: int) -> None:
    """2D landmarks + skeleton over the image and 3D landmarks + skeleton in the scene (or a Clear)."""
    flag = int(landmarks["flag"][row])
    if flag:
        names = [f.name.lower() for f in HandFlag if f.value and flag & f.value]
        rec.log(E.EVENTS, rr.TextLog(f"hands: {', '.join(names)}", level=rr.TextLogLevel.WARN))
    if not bool(landmarks["valid"][row]):
        for path in (E.LANDMARKS_2D, E.SKELETON_2D, E.LANDMARKS_3D, E.SKELETON_3D):
            rec.log(path, rr.Clear(recursive=False))
        return
    pixels = landmarks["landmarks_px"][row].astype(np.float32)
    points = landmarks["landmarks_cam"][row].astype(np.float32)
    ids = np.arange(len(pixels))
    rec.log(E.LANDMARKS_2D, rr.Points2D(pixels, radii=E.LANDMARK_RADIUS_PX, colors=E.LANDMARK_COLOR, keypoint_ids=ids, draw_order=E.LANDMARK_DRAW_ORDER))
    rec.log(E.SKELETON_2D, rr.LineStrips2D(E.hand_strips(pixels), colors=E.SKELETON_COLOR, draw_order=E.SKELETON_DRAW_ORDER))
    rec.log(E.LANDMARKS_3D, rr.Points3D(points, radii=E.LANDMARK_RADIUS_M, colors=E.LANDMARK_COLOR, keypoint_ids=ids))
    rec.log(E.SKELETON_3D, rr.LineStrips3D(E.hand_strips(points), colors=E.SKELETON_COLOR, radii=E.LINE_RADIUS_M))


def log_mask(
    rec: rr.RecordingStream, mask: np.ndarray, color: np.ndarray, depth_m: np.ndarray, data: EpisodeArtifacts
) -> None:
    """The mask as a segmentation overlay, and the pixels it removes as a 3D cloud (in the crop)."""
    rec.log(E.MASK, rr.SegmentationImage(mask.astype(np.uint8) * np.uint8(E.MASK_CLASS_ID), opacity=E.MASK_OPACITY, draw_order=E.MASK_DRAW_ORDER))
    removed, _ = rgbd_to_points(color, depth_m, data.intrinsics, ~mask, data.workspace_box)
    rec.log(E.EMBODIMENT_CLOUD, rr.Points3D(removed, colors=E.EMBODIMENT_COLOR, radii=E.EMBODIMENT_POINT_RADIUS_M))


def log_pose(rec: rr.RecordingStream, path: str, pose: np.ndarray, axis_length: float) -> None:
    """A 4×4 `T_cam_x` as a transform with visible axes (x red, y green, z blue)."""
    rec.log(path, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), rr.TransformAxes3D(axis_length=axis_length))


def log_gripper_frame(rec: rr.RecordingStream, gripper: dict[str, np.ndarray], row: int) -> None:
    """The raw gripper frame (frames stage) with its width as a label and a scalar."""
    if not bool(gripper["valid"][row]):
        rec.log(E.GRIPPER_FRAME, rr.Clear(recursive=True))
        rec.log(E.EVENTS, rr.TextLog(f"frames: {GripperFlag(int(gripper['flag'][row])).name.lower()}", level=rr.TextLogLevel.WARN))
        return
    width = float(gripper["raw_width"][row])
    log_pose(rec, E.GRIPPER_FRAME, gripper["T_cam_gripper"][row], E.GRIPPER_AXIS_LENGTH_M)
    rec.log(E.GRIPPER_LABEL, rr.Points3D([[0.0, 0.0, 0.0]], radii=E.LANDMARK_RADIUS_M, labels=[f"w = {width * 1000:.0f} mm"]))
    rec.log(E.WIDTH_RAW_PLOT, rr.Scalars(width))


def log_actions(rec: rr.RecordingStream, actions: dict[str, np.ndarray], row: int, previous_phase: int | None) -> int | None:
    """Filtered pose, width, phase, recovery flag and the next `CHUNK_LENGTH` action positions.

    Returns the frame's phase (for announcing phase changes), None when the frame is not kept.
    """
    if not bool(actions["kept"][row]):
        for path in (E.ACTION_CHUNK, E.CER_POSE):
            rec.log(path, rr.Clear(recursive=True))
        return None
    segment = actions["segment"]
    same_segment = np.flatnonzero((segment == segment[row]) & actions["kept"])
    upcoming = same_segment[same_segment >= row][: E.CHUNK_LENGTH]
    chunk = actions["action_cam"][upcoming, :3].astype(np.float32)
    rec.log(E.ACTION_CHUNK, rr.LineStrips3D([chunk], colors=E.ACTION_CHUNK_COLOR, radii=E.LINE_RADIUS_M), rr.Points3D(chunk, radii=E.LANDMARK_RADIUS_M, colors=E.ACTION_CHUNK_COLOR))
    log_pose(rec, E.CER_POSE, actions["pose"][row], E.CER_POSE_AXIS_LENGTH_M)
    phase = int(actions["phase"][row])
    rec.log(E.PHASE_PLOT, rr.Scalars(phase))
    rec.log(E.RECOVERY_PLOT, rr.Scalars(float(bool(actions["recovery_eligible"][row]))))
    rec.log(E.WIDTH_FILTERED_PLOT, rr.Scalars(float(actions["width"][row])))
    if phase != previous_phase:
        rec.log(E.EVENTS, rr.TextLog(f"phase: {Phase(phase).name.lower()}", level=rr.TextLogLevel.INFO))
    return phase


def log_canonical(rec: rr.RecordingStream, data: EpisodeArtifacts, cloud_index: int | None) -> None:
    """Scene cloud (own colours), CER cloud (highlight colour) and the canonical RGB view."""
    if cloud_index is None:
        for path in (E.SCENE_CLOUD, E.CER_CLOUD, E.CANONICAL_VIEW):
            rec.log(path, rr.Clear(recursive=False))
        return
    points, labels = data.clouds[cloud_index]
    scene = points[labels == LABEL_SCENE]
    cer = points[labels == LABEL_CER, :3]
    rec.log(E.SCENE_CLOUD, rr.Points3D(scene[:, :3], colors=E.to_rgb8(scene[:, 3:]), radii=E.CLOUD_POINT_RADIUS_M))
    rec.log(E.CER_CLOUD, rr.Points3D(cer, colors=E.CER_COLOR, radii=E.CER_POINT_RADIUS_M))
    if data.views is not None:
        rec.log(E.CANONICAL_VIEW, rr.Image(data.views[cloud_index]).compress(jpeg_quality=E.JPEG_QUALITY))


def log_episode(
    rec: rr.RecordingStream,
    workspace: Path,
    episode: str,
    stages: Sequence[str] | None = None,
    options: RunOptions | None = None,
) -> EpisodeArtifacts:
    """Log `episode` of `workspace` to `rec`: every frame, for the chosen stages (default all)."""
    chosen = check_stages(stages)
    data = load_episode_artifacts(workspace, episode, chosen, options)
    if data.stale:
        rec.log(E.EVENTS, rr.TextLog(f"stale (inputs changed since the run): {', '.join(data.stale)}", level=rr.TextLogLevel.WARN), static=True)
    log_static(rec, data)
    frames, meta = data.frames, data.meta
    cloud_of_frame = {int(f): i for i, f in enumerate(data.clouds.frame_index)} if data.clouds is not None else {}
    needs_pixels = "ingest" in chosen or data.masks is not None
    phase: int | None = None
    for row in range(data.num_frames):
        index = int(frames["frame_index"][row])
        rec.set_time(E.FRAME_TIMELINE, sequence=index)
        rec.set_time(E.TIME_TIMELINE, duration=float(frames["timestamp"][row]))
        if needs_pixels:
            color = read_color(Path(frames["color_path"][row]), index)
            depth_raw = read_depth_raw(Path(frames["depth_path"][row]), index)
            if "ingest" in chosen:
                log_images(rec, color, depth_raw, meta.depth_scale)
            if data.masks is not None:
                depth_m = depth_raw.astype(np.float32) * np.float32(meta.depth_scale)
                log_mask(rec, data.masks[row], color, depth_m, data)
        if data.landmarks is not None:
            log_hand(rec, data.landmarks, row)
        if data.gripper is not None:
            log_gripper_frame(rec, data.gripper, row)
        if data.actions is not None:
            phase = log_actions(rec, data.actions, row, phase)
        if data.clouds is not None:
            log_canonical(rec, data, cloud_of_frame.get(index))
    logger.info("logged %s: %d frames, stages %s", episode, data.num_frames, ", ".join(chosen))
    return data
