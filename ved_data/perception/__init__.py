"""Hand perception: 2D/3D hand landmarks, metric lifting with depth, embodiment masks.

Modules, one job each:

- :mod:`~ved_data.perception.hand_model` — build / verify the MediaPipe ``hand_landmarker.task``.
- :mod:`~ved_data.perception.landmarks` — per-frame MediaPipe landmarks over an episode (VIDEO mode).
- :mod:`~ved_data.perception.lifting` — camera-frame metric 3D landmarks from depth + a rigid fit.
- :mod:`~ved_data.perception.masks` — hand + forearm masks by depth-connected region growing.
- :mod:`~ved_data.perception.backends` — the landmark / mask backend interfaces and registry.

Names are imported lazily so that ``python -m ved_data.perception.hand_model`` and light users do
not pay for importing MediaPipe or OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "default_model_path": "hand_model",
    "install_hand_model": "hand_model",
    "require_hand_model": "hand_model",
    "verify_hand_model": "hand_model",
    "EpisodeLandmarks": "landmarks",
    "FrameFlag": "landmarks",
    "HandDetection": "landmarks",
    "HandLandmarkerConfig": "landmarks",
    "detect_episode_landmarks": "landmarks",
    "detect_image_hands": "landmarks",
    "EpisodeLift": "lifting",
    "LiftConfig": "lifting",
    "LiftResult": "lifting",
    "lift_episode": "lifting",
    "lift_landmarks": "lifting",
    "MASK_DILATION_PX": "masks",
    "MaskConfig": "masks",
    "MaskInfo": "masks",
    "decode_masks": "mask_codec",
    "embodiment_mask": "masks",
    "encode_masks": "mask_codec",
    "LandmarkBackend": "backends",
    "MaskBackend": "backends",
    "get_landmark_backend": "backends",
    "get_mask_backend": "backends",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module_name = _EXPORTS.get(name)
    if module_name is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module_name}"), name)
