"""`ved-data bench pipeline`: end-to-end throughput of `ingest` + `canonicalize` against its floor.

For each resolution a generated 30 fps episode (see `ved_data.synth`) is run through the two
commands a user runs, each as its own `ved-data` process with `--jobs 1` (wall time and the peak
resident memory of the process tree are sampled while it runs). Then, in the same run:

- per-stage ms/frame, from the `seconds` every stage writes into its manifest;
- the fixed cost per command: the same two commands re-run on the warm cache (every stage is
  skipped, so what is left is start-up, imports and cache validation);
- the floor: decoding the colour and depth frames plus the MediaPipe landmarker (VIDEO mode, the
  recipe's settings) alone on the same frames, in this process — the work no pipeline can skip;
- `ratio_vs_floor` = end-to-end seconds per frame ÷ floor seconds per frame.

The commands' stages work on `frame_threads` threads (`ved_data.prefetch`: the CPUs, or
`VED_DATA_FRAME_THREADS`); the floor runs on one, as the landmarker must (frames in order).

Rendering episodes is slow (SDF sphere tracing), so they are cached on disk under a folder named
by their parameters (`generated_episode`); a second run reuses them.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ved_data.bench.parallel import run_measured
from ved_data.prefetch import frame_threads

logger = logging.getLogger(__name__)

RESOLUTIONS = ((640, 480), (1280, 720))
BENCH_FPS = 30.0
BENCH_SECONDS = 10.0
# Focal length per image width: 600 px at 640 (the generator's default) and a D415's ~920 px at 1280.
FOCAL_PX = {640: 600.0, 1280: 920.0}
# Bump when the cached episodes must be rendered again (e.g. the generator's output changed).
EPISODE_CACHE_VERSION = 1
DEFAULT_CACHE = Path(os.environ.get("VED_DATA_BENCH_CACHE", Path.home() / ".cache" / "ved-data" / "bench-episodes"))
TASK = "pour_balls"


def episode_cache_name(width: int, height: int, n_frames: int, fps: float, seed: int) -> str:
    """The cache folder name: every parameter that decides the rendered episode."""
    return f"v{EPISODE_CACHE_VERSION}_{width}x{height}_{n_frames}f_{fps:g}fps_seed{seed}_noise"


def generated_episode(cache: Path, width: int, height: int, n_frames: int, fps: float, seed: int = 0) -> Path:
    """A raw root holding one generated episode with these parameters, rendered on first use only.

    Rendered into a temporary sibling and renamed, so an interrupted render leaves no half episode.
    """
    root = Path(cache) / episode_cache_name(width, height, n_frames, fps, seed)
    if (root / "synth_000" / "capture.json").is_file():
        return root
    from ved_data.synth import SynthEpisodeConfig, render_episode, write_episode
    from ved_data.synth.writer import dataset_episode_config

    focal = FOCAL_PX.get(width, 600.0 * width / 640)
    base = SynthEpisodeConfig(n_frames=n_frames, fps=fps, width=width, height=height, fx=focal, fy=focal)
    config = replace(dataset_episode_config(base, seed, 0), depth_noise=True, width=width, height=height, fx=focal, fy=focal)
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}."))
    logger.info("rendering a %dx%d benchmark episode of %d frames (cached in %s)", width, height, n_frames, root)
    write_episode(render_episode(config), tmp / "synth_000")
    tmp.rename(root)
    return root


def _linked_episode(raw_root: Path, order: Sequence[int], dest: Path) -> Path:
    """A raw root whose one episode plays the frames of `raw_root`'s episode in `order` (frames
    hard-linked, not copied; timestamps continued)."""
    source = Path(raw_root) / "synth_000"
    meta = json.loads((source / "capture.json").read_text())
    colors, depths = sorted((source / "color").iterdir()), sorted((source / "depth").iterdir())
    episode = Path(dest) / "synth_000"
    for sub in ("color", "depth"):
        (episode / sub).mkdir(parents=True, exist_ok=True)
    for frame, source_frame in enumerate(order):
        for path, sub in ((colors[source_frame], "color"), (depths[source_frame], "depth")):
            target = episode / sub / f"{frame:06d}{path.suffix}"
            if not target.exists():
                os.link(path, target)
    meta["timestamps"] = [t / meta["fps"] for t in range(len(order))]
    (episode / "capture.json").write_text(json.dumps(meta))
    return Path(dest)


def _frame_count(raw_root: Path) -> int:
    return len(list((Path(raw_root) / "synth_000" / "color").iterdir()))


def repeated_episode(raw_root: Path, repeats: int, dest: Path) -> Path:
    """A raw root whose one episode plays the episode of `raw_root` `repeats` times over: a long
    episode for memory checks without rendering one."""
    return _linked_episode(raw_root, list(range(_frame_count(raw_root))) * repeats, dest)


def looped_episode(raw_root: Path, n_frames: int, dest: Path) -> Path:
    """A raw root whose one episode plays the episode of `raw_root` forward, back, forward, ... for
    `n_frames` frames: a long episode whose motion stays continuous (no jump back to the first
    frame, which would make the hand tracker detect afresh), made from a short render."""
    count = _frame_count(raw_root)
    cycle = list(range(count)) + list(range(count - 2, 0, -1)) if count > 2 else list(range(count))
    return _linked_episode(raw_root, [cycle[frame % len(cycle)] for frame in range(n_frames)], dest)


def stage_seconds(workspace: Path) -> dict[str, float]:
    """Seconds per stage, summed over the completed artifacts' manifests of a workspace."""
    totals: dict[str, float] = defaultdict(float)
    for manifest in Path(workspace).rglob("manifest.json"):
        data = json.loads(manifest.read_text())
        if "stage" in data and "seconds" in data:
            totals[data["stage"]] += float(data["seconds"])
    return dict(totals)


def floor_seconds(raw_root: Path, recipe_name: str = TASK) -> tuple[float, int, dict[str, float]]:
    """(seconds, frames, parts): decode colour + depth of every frame and run the landmarker on them,
    alone; `parts` splits the seconds into colour decoding, depth decoding and the rest (the landmarker)."""
    from ved_data.capture import discover_episodes, open_episode, read_color, read_depth_raw
    from ved_data.native_output import captured_native_output
    from ved_data.perception.landmarks import detect_episode_landmarks
    from ved_data.recipe import load_recipe
    from ved_data.stages.hands import landmarker_config
    from ved_data.perception.hand_model import require_hand_model

    episode = open_episode(discover_episodes(raw_root)[0])
    config = landmarker_config(load_recipe(recipe_name))
    config.model_path = require_hand_model(config.model_path)
    parts = {"decode_color_s": 0.0, "decode_depth_s": 0.0}
    start = time.perf_counter()

    def frames():
        for index, (color_path, depth_path) in enumerate(zip(episode.color_paths, episode.depth_paths)):
            begin = time.perf_counter()
            read_depth_raw(depth_path, index)
            middle = time.perf_counter()
            color = read_color(color_path, index)
            parts["decode_depth_s"] += middle - begin
            parts["decode_color_s"] += time.perf_counter() - middle
            yield color

    with captured_native_output("bench floor"):
        detect_episode_landmarks(frames(), episode.meta.fps, config)
    total = time.perf_counter() - start
    parts["landmarker_s"] = total - parts["decode_color_s"] - parts["decode_depth_s"]
    return total, episode.num_frames, parts


def _measure_command(command: list[str]) -> tuple[float, int]:
    seconds, peak, code = run_measured(command)
    if code != 0:
        raise RuntimeError(f"`{' '.join(command)}` exited with {code}")
    return seconds, peak


def bench_resolution(raw_root: Path, workdir: Path, width: int, height: int, n_frames: int) -> dict[str, Any]:
    """Figures of one resolution (keys prefixed `<W>x<H>_`)."""
    cli = str(Path(sys.executable).with_name("ved-data"))
    ws = workdir / f"ws-{width}x{height}"
    ingest = [cli, "ingest", str(raw_root), "--task", TASK, "-w", str(ws), "--jobs", "1"]
    canonicalize = [cli, "canonicalize", "-w", str(ws), "--jobs", "1"]
    ingest_s, ingest_rss = _measure_command(ingest)
    canonical_s, canonical_rss = _measure_command(canonicalize)
    stages = stage_seconds(ws)
    fixed_ingest_s, _ = _measure_command(ingest)  # warm cache: start-up, imports, cache checks only
    fixed_canonical_s, _ = _measure_command(canonicalize)
    floor_s, floor_frames, floor_parts = floor_seconds(raw_root)
    if floor_frames != n_frames:
        raise RuntimeError(f"{raw_root}: {floor_frames} frames, expected {n_frames}")
    total_s = ingest_s + canonical_s
    prefix = f"{width}x{height}_"
    figures: dict[str, Any] = {f"{prefix}stage_{name}_ms_per_frame": 1e3 * s / n_frames for name, s in sorted(stages.items())}
    figures.update({
        f"{prefix}frames": n_frames,
        f"{prefix}ingest_s": ingest_s,
        f"{prefix}canonicalize_s": canonical_s,
        f"{prefix}fixed_cost_ingest_s": fixed_ingest_s,
        f"{prefix}fixed_cost_canonicalize_s": fixed_canonical_s,
        f"{prefix}end_to_end_ms_per_frame": 1e3 * total_s / n_frames,
        f"{prefix}frames_per_s": n_frames / total_s,
        f"{prefix}peak_rss_mb": max(ingest_rss, canonical_rss) / 2**20,
        f"{prefix}peak_rss_ingest_mb": ingest_rss / 2**20,
        f"{prefix}peak_rss_canonicalize_mb": canonical_rss / 2**20,
        f"{prefix}floor_ms_per_frame": 1e3 * floor_s / n_frames,
        **{f"{prefix}floor_{name.removesuffix('_s')}_ms_per_frame": 1e3 * s / n_frames for name, s in floor_parts.items()},
        f"{prefix}ratio_vs_floor": total_s / floor_s,
        f"{prefix}ratio_vs_floor_without_fixed_cost": (total_s - fixed_ingest_s - fixed_canonical_s) / floor_s,
    })
    return figures


def bench_memory(raw_root: Path, repeats: int, workdir: Path, width: int, height: int) -> dict[str, Any]:
    """Peak RSS of `ingest` and `canonicalize` (--jobs 1) on the episode played `repeats` times."""
    tmp = Path(tempfile.mkdtemp(dir=workdir, prefix="ved-bench-memory-"))
    try:
        raw = repeated_episode(raw_root, repeats, tmp / "raw")
        cli = str(Path(sys.executable).with_name("ved-data"))
        ws = tmp / "ws"
        frames = len(list((raw / "synth_000" / "color").iterdir()))
        _, ingest_rss = _measure_command([cli, "ingest", str(raw), "--task", TASK, "-w", str(ws), "--jobs", "1"])
        _, canonical_rss = _measure_command([cli, "canonicalize", "-w", str(ws), "--jobs", "1"])
        stages = stage_seconds(ws)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    prefix = f"{width}x{height}_x{repeats}_"
    figures = {f"{prefix}frames": frames, f"{prefix}peak_rss_ingest_mb": ingest_rss / 2**20,
               f"{prefix}peak_rss_canonicalize_mb": canonical_rss / 2**20}
    figures.update({f"{prefix}stage_{name}_ms_per_frame": 1e3 * s / frames for name, s in sorted(stages.items())})
    return figures


TEN_MINUTES_AT_30_FPS = 18_000


def memory_growth(figures: dict[str, Any], resolution: str, repeats: Sequence[int]) -> dict[str, Any]:
    """Peak RSS growth per 1000 frames of each command, between the shortest and the longest of the
    repeated episodes, and the peak RSS that growth extrapolates to for a ten-minute 30 fps episode."""
    if len(set(repeats)) < 2:
        return {}
    short, long = min(repeats), max(repeats)
    out: dict[str, Any] = {}
    for command in ("ingest", "canonicalize"):
        frames = [figures[f"{resolution}_x{r}_frames"] for r in (short, long)]
        rss = [figures[f"{resolution}_x{r}_peak_rss_{command}_mb"] for r in (short, long)]
        per_frame = (rss[1] - rss[0]) / (frames[1] - frames[0])
        out[f"{resolution}_{command}_rss_growth_mb_per_1000_frames"] = 1000 * per_frame
        out[f"{resolution}_{command}_rss_extrapolated_mb_at_{TEN_MINUTES_AT_30_FPS}_frames"] = (
            rss[1] + per_frame * (TEN_MINUTES_AT_30_FPS - frames[1]))
    return out


def bench_pipeline(
    seconds: float = BENCH_SECONDS,
    fps: float = BENCH_FPS,
    resolutions: Sequence[tuple[int, int]] = RESOLUTIONS,
    cache: Path = DEFAULT_CACHE,
    seed: int = 0,
    workdir: Path | None = None,
    memory_repeats: Sequence[int] = (),
    raw: Path | None = None,
    render_seconds: float | None = None,
) -> dict[str, Any]:
    """Figures of every resolution; with `memory_repeats`, also the peak RSS of each resolution's
    episode played that many times over (memory must not grow with the episode's length).
    With `raw` (a raw root holding one episode folder `synth_000`), that episode instead of generated ones.
    With `render_seconds` shorter than `seconds`, only that much is rendered and played forward and back."""
    n_frames = max(10, int(round(seconds * fps)))
    rendered_frames = n_frames if render_seconds is None else min(n_frames, max(10, int(round(render_seconds * fps))))
    figures: dict[str, Any] = {"seconds": n_frames / fps, "fps": fps, "jobs": 1, "episode_cache": str(cache),
                               "rendered_seconds": rendered_frames / fps}
    if raw is not None:
        from ved_data.capture import discover_episodes, open_episode

        episode = open_episode(discover_episodes(raw)[0])
        resolutions = [(episode.meta.camera.width, episode.meta.camera.height)]
        n_frames, fps = episode.num_frames, episode.meta.fps
        rendered_frames = n_frames
        figures.update({"seconds": n_frames / fps, "fps": fps, "raw": str(raw), "rendered_seconds": None})
    for width, height in resolutions:
        raw_root = Path(raw) if raw is not None else generated_episode(cache, width, height, rendered_frames, fps, seed)
        tmp = Path(tempfile.mkdtemp(dir=workdir, prefix="ved-bench-pipeline-"))
        try:
            if raw is None and rendered_frames < n_frames:
                raw_root = looped_episode(raw_root, n_frames, tmp / "looped")
            figures.update(bench_resolution(raw_root, tmp, width, height, n_frames))
            for repeats in memory_repeats:
                figures.update(bench_memory(raw_root, repeats, tmp, width, height))
            figures.update(memory_growth(figures, f"{width}x{height}", memory_repeats))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    ratios = [figures[f"{w}x{h}_ratio_vs_floor"] for w, h in resolutions]
    figures["ratio_vs_floor_max"] = float(np.max(ratios))
    figures["cpu_count"] = os.cpu_count()
    figures["frame_threads"] = frame_threads()  # what the commands' stages used (they inherit the environment)
    return figures
