"""Regenerate the bundled example capture `examples/raw/` (deterministic, byte for byte).

Three short synthetic episodes of a right hand approaching, pinching, carrying and releasing
an object on a table (see examples/README.md for the ground-truth definitions). Re-running
this script rewrites identical files: every random draw comes from the fixed seeds below and
every encoder runs with fixed settings.

    .venv/bin/python examples/generate_example.py            # writes examples/raw/
    .venv/bin/python examples/generate_example.py --out DIR  # somewhere else
    .venv/bin/python examples/generate_example.py --verify-only  # MediaPipe check of raw/
"""

from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from ved_data.synth import D415NoiseModel, SynthEpisodeConfig, render_episode, write_episode

EXAMPLE_EPISODES = (
    # (seed, n_frames, occlusion)
    (11, 36, True),
    (23, 34, False),
    (37, 36, True),
)
EXAMPLE_DEPTH_NOISE = True
"""D415-like depth artefacts (z² noise, edge flying pixels, stereo shadows, holes), so the example
looks like a real sensor's output."""
EXAMPLE_NOISE_MODEL = D415NoiseModel(correlated_fraction=1.0, correlation_px=5.0)
"""Mild variant: the noise is all spatially smooth (as after the D415's own filtering); its
per-pixel white share would double the depth PNGs' size and break the 15 MB budget."""
EXAMPLE_COLOR_FORMAT = "jpg"
EXAMPLE_JPEG_QUALITY = 92
"""Lossless PNG colour (~310 KB a frame) would not fit the 15 MB budget of examples/."""
EPISODE_DIR = "episode_{:03d}"
MODEL_PATH = Path.home() / ".cache" / "ved-data" / "models" / "hand_landmarker.task"


def verify_with_mediapipe(raw_root: Path) -> None:
    """Run MediaPipe's HandLandmarker (VIDEO mode) on the written colour frames of every episode
    and print the detection rate and the mean 2D landmark error against keypoints_2d."""
    import mediapipe as mp
    from mediapipe.tasks.python import BaseOptions, vision

    for folder in sorted(raw_root.glob("episode_*")):
        with np.load(folder / "ground_truth" / "ground_truth.npz") as gt:
            keypoints_2d = gt["keypoints_2d"]
            timestamps = gt["timestamps"]
        frames = sorted((folder / "color").iterdir())
        options = vision.HandLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(MODEL_PATH)),
                                               num_hands=2, running_mode=vision.RunningMode.VIDEO)
        errors = []
        with vision.HandLandmarker.create_from_options(options) as landmarker:
            for t, path in enumerate(frames):
                rgb = np.ascontiguousarray(cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1])
                h, w = rgb.shape[:2]
                result = landmarker.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb),
                                                     int(round(timestamps[t] * 1000)))
                per_hand = [np.linalg.norm(np.array([[p.x * w, p.y * h] for p in hand]) - keypoints_2d[t], axis=1).mean()
                            for hand in result.hand_landmarks]  # match by landmarks, not by label
                if per_hand:
                    errors.append(min(per_hand))
        print(f"{folder.name}: hand found in {len(errors)}/{len(frames)} frames "
              f"({100 * len(errors) / len(frames):.0f} %), mean 2D landmark error "
              f"{np.mean(errors) if errors else float('nan'):.1f} px")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "raw")
    parser.add_argument("--verify", action="store_true", help="run MediaPipe on the result afterwards")
    parser.add_argument("--verify-only", action="store_true", help="only run the MediaPipe check")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.verify_only:
        verify_with_mediapipe(args.out)
        return
    if args.out.exists():
        shutil.rmtree(args.out)
    start = time.perf_counter()
    n_frames = 0
    for index, (seed, frames, occlusion) in enumerate(EXAMPLE_EPISODES):
        config = SynthEpisodeConfig(seed=seed, n_frames=frames, fps=10.0, occlusion=occlusion,
                                    depth_noise=EXAMPLE_DEPTH_NOISE, depth_noise_model=EXAMPLE_NOISE_MODEL,
                                    hand_side="right")
        write_episode(render_episode(config), args.out / EPISODE_DIR.format(index), EXAMPLE_COLOR_FORMAT,
                      EXAMPLE_JPEG_QUALITY)
        n_frames += frames
    elapsed = time.perf_counter() - start
    print(f"wrote {len(EXAMPLE_EPISODES)} episodes, {n_frames} frames to {args.out} "
          f"in {elapsed:.1f} s ({elapsed / n_frames:.2f} s/frame)")
    if args.verify:
        verify_with_mediapipe(args.out)


if __name__ == "__main__":
    main()
