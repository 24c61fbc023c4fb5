"""hands: 2-D hand landmarks per frame (MediaPipe, VIDEO mode) lifted to metric 3-D with depth.

Missed frames are flagged (`no_hand`, `other_hand_only`, `depth_missing`, `fit_residual_high`),
never invented; the `two_hands` flag is informational (the acting hand is still picked). The
counters in the manifest say how many frames each reason hit, and `ved-data status` shows them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.native_output import captured_native_output
from ved_data.perception.hand_model import require_hand_model
from ved_data.perception.backends import get_landmark_backend
from ved_data.perception.landmarks import FrameFlag, HandLandmarkerConfig
from ved_data.perception.lifting import LiftConfig, lift_episode
from ved_data.prefetch import prefetched
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext


DEFAULT_LANDMARK_BACKEND = "mediapipe"


def landmark_backend_settings(recipe: Recipe) -> tuple[str, dict[str, Any]]:
    """(backend name, its options) from the recipe's `[hands]` section (`backend` defaults to mediapipe)."""
    options = dict(recipe.hands)
    return options.pop("backend", DEFAULT_LANDMARK_BACKEND), options


def landmarker_config(recipe: Recipe) -> HandLandmarkerConfig:
    name, options = landmark_backend_settings(recipe)
    return HandLandmarkerConfig(**options) if name == DEFAULT_LANDMARK_BACKEND else HandLandmarkerConfig()


def make_landmark_backend(recipe: Recipe, episode: str):
    """The configured landmark backend; string options may name the episode as `{episode}`."""
    name, options = landmark_backend_settings(recipe)
    if name == DEFAULT_LANDMARK_BACKEND:
        config = HandLandmarkerConfig(**options)
        config.model_path = require_hand_model(config.model_path)
        return get_landmark_backend(name, config=config)
    return get_landmark_backend(name, **{k: v.format(episode=episode) if isinstance(v, str) else v for k, v in options.items()})


def lift_config(recipe: Recipe) -> LiftConfig:
    return LiftConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in recipe.lifting.items()})


def _jsonable(config: Any) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(config).items()}


class LazyColorFrames:
    """The episode's colour frames as a sized iterable, decoded one at a time as the detector asks:
    an episode's frames never sit in memory together, and a backend that needs no pixels
    (precomputed landmarks only check the count) decodes none."""

    def __init__(self, paths: np.ndarray, indices: np.ndarray):
        self.paths, self.indices = paths, indices

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self):
        # Decoded a frame or two ahead on a thread: PNG decoding releases the GIL, so it overlaps the detector.
        return prefetched(lambda item: read_color(Path(item[0]), int(item[1])), zip(self.paths, self.indices))


class HandsStage(Stage):
    name = "hands"
    version = 5  # 2: a seen fingertip beats a model tip far behind it (lifting._fingertip_points); 3: tracker warm-up, repeated frames, episode residual threshold; 4: + measured_cam, tip_measured columns; 5: one-hand tracker + periodic second-hand checks (landmarks.HandLandmarkerConfig.second_hand_check_frames)
    depends_on = ("ingest",)

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        name, backend_options = landmark_backend_settings(recipe)
        if name == DEFAULT_LANDMARK_BACKEND:
            backend_options = _jsonable(landmarker_config(recipe))
            backend_options.pop("model_path", None)  # a machine-local path; the bundle itself is checksum-pinned
        return {"backend": name, "landmarker": backend_options, "lifting": _jsonable(lift_config(recipe))}

    def run(self, ctx: StageContext) -> None:
        meta = CaptureMeta.model_validate_json((ctx.inputs["ingest"] / artifacts.CAPTURE_COPY).read_text())
        frames = artifacts.load_table(ctx.inputs["ingest"] / artifacts.FRAMES_TABLE)
        indices = frames["frame_index"]
        backend = make_landmark_backend(ctx.recipe, ctx.episode.name if ctx.episode else "")
        colors = LazyColorFrames(frames["color_path"], indices)
        with captured_native_output(backend.name):
            landmarks = backend.detect(colors, meta.fps, episode=ctx.episode.name if ctx.episode else None)
        depth_scale = np.float32(meta.depth_scale)
        depths = prefetched(lambda item: read_depth_raw(Path(item[0]), int(item[1])).astype(np.float32) * depth_scale,
                            zip(frames["depth_path"], indices))
        camera = meta.camera
        lifted = lift_episode(landmarks, depths, (camera.fx, camera.fy, camera.cx, camera.cy), lift_config(ctx.recipe))
        artifacts.write_table(
            ctx.output / artifacts.LANDMARKS_TABLE,
            {
                "frame_index": indices,
                "valid": lifted.valid,
                "flag": lifted.flag.astype(np.uint8),
                "confidence": landmarks.confidence.astype(np.float32),
                "handedness": landmarks.handedness.astype(str),
                "num_hands": landmarks.num_hands.astype(np.int8),
                "landmarks_px": landmarks.landmarks_px.astype(np.float32),
                "world_landmarks": landmarks.world_landmarks.astype(np.float32),
                "landmarks_cam": lifted.landmarks_cam.astype(np.float32),
                "measured_cam": lifted.measured_cam.astype(np.float32),
                "tip_measured": lifted.tip_measured,
                "fit_residual": lifted.residual_m.astype(np.float32),
                "fit_inliers": lifted.num_inliers.astype(np.int16),
            },
            metadata={"acting_hand": landmarks.hand, "source": landmarks.source},
        )
        ctx.count("frames", len(indices))
        ctx.count("valid_frames", int(lifted.valid.sum()))
        for member in FrameFlag:
            if member.value:
                hits = int(((lifted.flag & member.value) > 0).sum())
                if hits:
                    ctx.count(f"flagged_{member.name.lower()}", hits)
