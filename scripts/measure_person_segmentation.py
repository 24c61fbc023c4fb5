#!/usr/bin/env python
"""Would MediaPipe's person segmentation help the arm masks? Measured on the hand-labelled real frames.

Why: issue #11 asks to measure the models the ``mediapipe==0.10.21`` wheel ships besides the hand
models (``selfie_segmentation.tflite``; BlazePose ``pose_landmark_full.tflite`` with its
segmentation output) on arm-only tabletop views before relying on them. This script runs them on
every frame of ``tests/data/real_labels`` and scores them exactly as ``ved-data bench real`` scores
our masks (arm coverage, share of the held object masked). The result is in docs/real-masks.md.

    .venv/bin/python scripts/measure_person_segmentation.py [--wheel mediapipe-0.10.21-...whl]

Without ``--wheel`` the wheel is fetched with pip, as ``python -m ved_data.perception.hand_model
install`` does. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np

from ved_data.bench.real import DEFAULT_LABELS
from ved_data.bench.synthetic import percentile_figures
from ved_data.perception.hand_model import download_source_wheel
from ved_data.perception.real_labels import load_labelled_sequences

SELFIE = "mediapipe/modules/selfie_segmentation/selfie_segmentation.tflite"
POSE_DETECTOR = "mediapipe/modules/pose_detection/pose_detection.tflite"
POSE_LANDMARKS = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"


def _models(wheel: Path, folder: Path) -> tuple[Path, Path]:
    """The selfie model and a BlazePose ``.task`` bundle (detector + landmarks, as the Tasks API wants)."""
    with zipfile.ZipFile(wheel) as archive:
        selfie = folder / "selfie_segmentation.tflite"
        selfie.write_bytes(archive.read(SELFIE))
        pose = folder / "pose_landmarker.task"
        with zipfile.ZipFile(pose, "w", zipfile.ZIP_STORED) as bundle:
            bundle.writestr("pose_detector.tflite", archive.read(POSE_DETECTOR))
            bundle.writestr("pose_landmarks_detector.tflite", archive.read(POSE_LANDMARKS))
    return selfie, pose


def _segmenters(selfie: Path, pose: Path) -> tuple[dict, dict[str, str]]:
    """Each model that loads, as a function image -> (H, W) bool; and why the others did not."""
    import mediapipe as mp
    from mediapipe.tasks import python as tasks
    from mediapipe.tasks.python import vision

    loaded, failed = {}, {}
    try:
        segmenter = vision.ImageSegmenter.create_from_options(vision.ImageSegmenterOptions(
            base_options=tasks.BaseOptions(model_asset_path=str(selfie)), output_confidence_masks=True))
        loaded["selfie_segmentation"] = lambda image: segmenter.segment(image).confidence_masks[0].numpy_view() > 0.5
    except Exception as exc:  # noqa: BLE001 - a model that does not load is a finding, not a crash
        failed["selfie_segmentation"] = str(exc)
    try:
        landmarker = vision.PoseLandmarker.create_from_options(vision.PoseLandmarkerOptions(
            base_options=tasks.BaseOptions(model_asset_path=str(pose)), output_segmentation_masks=True))

        def pose_mask(image):
            result = landmarker.detect(image)
            if not result.segmentation_masks:
                return np.zeros((image.height, image.width), bool)
            return result.segmentation_masks[0].numpy_view() > 0.5

        loaded["blazepose_segmentation"] = pose_mask
    except Exception as exc:  # noqa: BLE001
        failed["blazepose_segmentation"] = str(exc)
    return {"image": mp.Image, "format": mp.ImageFormat.SRGB, **loaded}, failed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", type=Path, help="the mediapipe==0.10.21 wheel (default: fetch it with pip)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        wheel = args.wheel or download_source_wheel(Path(tmp))
        selfie, pose = _models(wheel, Path(tmp))
        segmenters, failed = _segmenters(selfie, pose)
        make_image, image_format = segmenters.pop("image"), segmenters.pop("format")
        scores: dict[str, dict[str, list[float]]] = {name: {"arm": [], "object": []} for name in segmenters}
        for sequence in load_labelled_sequences(DEFAULT_LABELS):
            for frame in sequence.frames:
                rgb = np.ascontiguousarray(cv2.cvtColor(cv2.imread(str(frame.image)), cv2.COLOR_BGR2RGB))
                image = make_image(image_format=image_format, data=rgb)
                for name, segment in segmenters.items():
                    mask = segment(image)
                    if frame.arm.any():
                        scores[name]["arm"].append(float(mask[frame.arm].mean()))
                    if frame.held and frame.held_object.any():
                        scores[name]["object"].append(float(mask[frame.held_object].mean()))
                print(sequence.name, frame.name, {n: (round(s["arm"][-1], 3)) for n, s in scores.items() if s["arm"]})
    figures: dict[str, object] = {f"{name}_failed_to_load": why for name, why in failed.items()}
    for name, by_layer in scores.items():
        figures.update(percentile_figures(f"{name}_arm_coverage", by_layer["arm"], 10))
        figures.update(percentile_figures(f"{name}_object_masked", by_layer["object"], 90))
    print(json.dumps(figures, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
