"""Regenerate the bundled example capture `examples/raw/` (deterministic, byte for byte).

Three short synthetic episodes of a right hand approaching, pinching, carrying and releasing
an object on a table (see examples/README.md for the ground-truth definitions). Re-running
this script rewrites identical files: every random draw comes from the fixed seeds below and
every encoder runs with fixed settings.

    .venv/bin/python examples/generate_example.py            # writes examples/raw/
    .venv/bin/python examples/generate_example.py --out DIR  # somewhere else
"""

from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "raw")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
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


if __name__ == "__main__":
    main()
