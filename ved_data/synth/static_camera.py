"""A small static-camera episode for tests: the arm enters from the image border, grasps, carries.

Why: the method's set-up is a fixed camera, and the pipeline's per-episode background model and
canonical RGB view (a per-pixel fill from other frames) are only testable on an episode where
the hand starts out of view, so that most pixels are seen free of the embodiment in some frame.
Rendering such an episode takes ~0.5 s a frame, so the written episode is cached under
~/.cache/ved-data/synth-episodes/, keyed by the config and the generator's source code, and
copied from there in well under a second.

Use in a test::

    from ved_data.synth.static_camera import write_static_camera_episode
    from ved_data.synth import load_masks

    folder = write_static_camera_episode(tmp_path / "raw" / "static_000")
    truth = load_masks(folder)            # (T, H, W) ground-truth hand + forearm mask
    # run the pipeline on tmp_path / "raw"; e.g. break the masks stage's output of one frame,
    # then check that no pixel with truth[broken] reaches another frame's canonical view.

`ground_truth/pixels.npz` (`load_pixel_truth`) adds the held object's mask and which pixels
carry invalid or flying depth; `ground_truth/ground_truth.npz` holds `phase` (approach frames
0-5, grasp 6-9, transport 10-15, release 16-19, retreat 20-23 at the default 24 frames).

What the default episode shows (seed 3, 320x240, checked with MediaPipe's HandLandmarker in
VIDEO mode): frames 0-1 have no embodiment pixel at all (clean background for every pixel the
hand later covers), in frame 2 the fingers enter at the top border (~1,100 px) and MediaPipe does
not find the hand yet, from frame 3 on it does in every frame (2-D error 3-6 px). So a test
that demands "no embodiment pixel reaches the canonical view" must allow for frame 2 (or use
frames >= 3), unless the pipeline masks an undetected entering arm.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Callable

from ved_data.synth.conditions import Conditions
from ved_data.synth.episode import SynthEpisodeConfig, render_episode
from ved_data.synth.writer import write_episode

logger = logging.getLogger(__name__)

STATIC_CAMERA_SEED = 3
"""A seed whose arm enters from the top border and whose hand MediaPipe finds at 320x240."""
STATIC_CAMERA_FRAMES = 24
STATIC_CAMERA_SIZE = (320, 240)
"""(width, height): a quarter of the paper's 640x480 pixel count, same field of view."""
CACHE_ROOT = Path.home() / ".cache" / "ved-data" / "synth-episodes"
CACHE_DIR_ENV = "VED_DATA_SYNTH_CACHE"
"""Environment variable that moves the cache (an empty value turns it off)."""


def static_camera_config(seed: int = STATIC_CAMERA_SEED, n_frames: int = STATIC_CAMERA_FRAMES,
                         width: int = STATIC_CAMERA_SIZE[0], height: int = STATIC_CAMERA_SIZE[1],
                         depth_noise: bool = True, conditions: Conditions | None = None,
                         fps: float = 10.0) -> SynthEpisodeConfig:
    """The episode's config: the arm from behind the object (entering at the top border), a
    small block held between the fingers, D415-like depth noise. Pass `conditions` to add more
    (arm_from_border is always on)."""
    base = conditions or Conditions(small_held_object=True)
    scale = width / 640.0
    return SynthEpisodeConfig(
        seed=seed, n_frames=n_frames, fps=fps, width=width, height=height, fx=600.0 * scale, fy=600.0 * scale,
        distance_range=(0.45, 0.75), depth_noise=depth_noise, occlusion=True,
        conditions=replace(base, arm_from_border=True),
    )


def _source_digest() -> str:
    """Hash of the generator's own source files: a code change invalidates the cache."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _cache_key(config: SynthEpisodeConfig) -> str:
    return hashlib.sha256((repr(config) + _source_digest()).encode()).hexdigest()[:20]


def _cache_root() -> Path | None:
    value = os.environ.get(CACHE_DIR_ENV)
    if value is None:
        return CACHE_ROOT
    return Path(value) if value else None


def write_cached_episode(folder: Path, cache_name: str | None, write: Callable[[Path], None], what: str) -> Path:
    """Write an episode into `folder` (new) with `write(folder)`, through the render cache: the
    first call for `cache_name` renders into the cache (staged, then renamed: a reader sees all or
    nothing), later calls copy it. `cache_name` None, or the cache switched off, writes directly."""
    folder = Path(folder)
    if folder.exists():
        raise FileExistsError(f"{folder}: already exists; the episode is written into a new folder")
    root = _cache_root() if cache_name is not None else None
    if root is None:
        write(folder)
        return folder
    cached = root / cache_name
    if not cached.is_dir():
        logger.info("rendering the %s episode into the cache %s", what, cached)
        root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-"))
        try:
            write(staging / "episode")
            try:
                os.rename(staging / "episode", cached)  # atomic: a reader sees all or nothing
            except OSError:
                if not cached.is_dir():  # not a concurrent writer's finished copy
                    raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(cached, folder)
    return folder


def write_static_camera_episode(folder: Path, config: SynthEpisodeConfig | None = None,
                                use_cache: bool = True) -> Path:
    """Write the static-camera episode (default: `static_camera_config()`) into `folder` in the
    raw capture format with its full ground truth (pixels.npz included); returns `folder`.

    The first call renders (~10-15 s at 320x240 on a loaded 2-core machine) and stores the result
    in the cache; later calls copy it.
    """
    config = config or static_camera_config()
    return write_cached_episode(folder, _cache_key(config) if use_cache else None,
                                lambda target: write_episode(render_episode(config), target, pixel_truth=True),
                                "static-camera")
