"""`ved-data bench hands|retarget|real|canonical|loader|pipeline|jobs|augment|deploy|readers|efr`: print benchmark figures (and JSON with --json)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.table import Table

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that print figures (accuracy and speed).")
out = Console(soft_wrap=True)
EXAMPLE_RAW = Path(__file__).resolve().parents[2] / "examples" / "raw"

JsonOpt = typer.Option(False, "--json", help="End with one line holding all figures as a JSON object.")
FpsOpt = typer.Option(10.0, "--fps", help="Frame rate of the generated episodes (same motion: scale --frames with it).")


def _show(title: str, figures: dict[str, Any], as_json: bool) -> None:
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in figures.items():
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    out.print(table)
    if as_json:
        print(json.dumps(figures, default=str))


@bench_app.command("hands")
def hands(
    episodes: int = typer.Option(4, help="Generated episodes (varied poses, 0.4–1.0 m, occlusion)."),
    frames: int = typer.Option(36, help="Frames per generated episode."),
    noise: bool = typer.Option(True, "--noise/--no-noise", help="RealSense-D415-like depth noise and holes."),
    seed: int = typer.Option(0),
    fps: float = FpsOpt,
    with_example: bool = typer.Option(True, "--with-example/--no-example", help="Also score examples/raw."),
    conditions: int = typer.Option(1, help="Episodes per hard real-capture condition group (6 groups; 0 = none)."),
    as_json: bool = JsonOpt,
) -> None:
    """Detection rate, landmark/grasp-point error, mask IoU, arm coverage, held-object loss (overall and per condition)."""
    from ved_data.bench.hands import bench_hands

    figures = bench_hands(episodes, frames, noise, seed, fps, EXAMPLE_RAW if with_example else None,
                          condition_episodes=conditions)
    _show("bench hands", figures, as_json)


@bench_app.command("readers")
def readers(as_json: bool = JsonOpt) -> None:
    """Azure Kinect registration (edge offsets, ms/frame) and conversion frames/s and memory per input format."""
    from ved_data.bench.readers import bench_readers

    _show("bench readers", bench_readers(), as_json)


@bench_app.command("multicam")
def multicam(as_json: bool = JsonOpt) -> None:
    """Several cameras: second-view mask coverage against ground truth, points the second camera adds, fusion cost."""
    from ved_data.bench.multicam import bench_multicam

    _show("bench multicam", bench_multicam(), as_json)


@bench_app.command("retarget")
def retarget(
    episodes: int = typer.Option(4), frames: int = typer.Option(36),
    noise: bool = typer.Option(True, "--noise/--no-noise"), seed: int = typer.Option(0),
    fps: float = FpsOpt,
    with_example: bool = typer.Option(True, "--with-example/--no-example"),
    as_json: bool = JsonOpt,
) -> None:
    """Translation / rotation / width error after filtering, jitter before/after, lag."""
    from ved_data.bench.retarget import bench_retarget

    figures = bench_retarget(episodes, frames, noise, seed, fps, EXAMPLE_RAW if with_example else None)
    _show("bench retarget", figures, as_json)


@bench_app.command("real")
def real(
    labels: Optional[Path] = typer.Option(None, help="Labels root (default: the repository's tests/data/real_labels)."),
    as_json: bool = JsonOpt,
) -> None:
    """Masks against hand-drawn outlines on real RGB-D frames: arm coverage, held object masked, flag rates."""
    from ved_data.bench.real import DEFAULT_LABELS, bench_real

    _show("bench real", bench_real(labels or DEFAULT_LABELS), as_json)


@bench_app.command("canonical")
def canonical(
    raw: Path = typer.Option(EXAMPLE_RAW, help="Raw root to benchmark on."),
    frames: int = typer.Option(10, help="Frames timed against Open3D."),
    as_json: bool = JsonOpt,
) -> None:
    """Canonical stage vs Open3D, export fps, bytes per frame, stored-cloud loader vs rebuilding."""
    from ved_data.bench.canonical import bench_canonical

    _show("bench canonical", bench_canonical(raw, frames), as_json)


@bench_app.command("pipeline")
def pipeline(
    seconds: float = typer.Option(10.0, help="Length of each generated episode (the issue's figure: 10 s)."),
    fps: float = typer.Option(30.0, help="Frame rate of the generated episodes."),
    resolution: list[str] = typer.Option(["640x480", "1280x720"], "--resolution", help="WxH to run (repeatable)."),
    cache: Optional[Path] = typer.Option(None, help="Folder caching the rendered episodes (default ~/.cache/ved-data/bench-episodes)."),
    memory_repeats: list[int] = typer.Option([], "--memory-repeats", help="Also measure peak RSS on each episode played N times over (repeatable)."),
    raw: Optional[Path] = typer.Option(None, help="A raw root with one episode folder synth_000 to use instead of generated episodes."),
    render_seconds: Optional[float] = typer.Option(
        None, help="Render only this many seconds and play them forward and back to --seconds (rendering a 10-s "
        "720p episode takes ~1 h here); default: render the whole episode."),
    frame_threads: Optional[int] = typer.Option(
        None, min=1, help="Threads per stage in the benchmarked commands (sets VED_DATA_FRAME_THREADS; default: the CPUs)."),
    as_json: bool = JsonOpt,
) -> None:
    """ingest + canonicalize end to end per resolution: per-stage ms/frame, frames/s, fixed cost, peak RSS, floor."""
    from ved_data.bench.pipeline import DEFAULT_CACHE, bench_pipeline
    from ved_data.prefetch import FRAME_THREADS_ENV

    if frame_threads is not None:
        os.environ[FRAME_THREADS_ENV] = str(frame_threads)

    sizes = [tuple(int(v) for v in r.lower().split("x")) for r in resolution]
    figures = bench_pipeline(seconds, fps, sizes, cache or DEFAULT_CACHE, memory_repeats=tuple(memory_repeats), raw=raw,
                             render_seconds=render_seconds)
    _show("bench pipeline", figures, as_json)


@bench_app.command("loader")
def loader(
    raw: Path = typer.Option(EXAMPLE_RAW, help="Raw root to export and benchmark on."),
    workspace: Optional[Path] = typer.Option(None, help="Re-use this workspace's (cached) export instead of a temporary one."),
    samples: int = typer.Option(200, help="Samples timed per fast figure (lerobot's unfixed path gets fewer)."),
    batch_size: int = typer.Option(8, help="DataLoader batch size."),
    as_json: bool = JsonOpt,
) -> None:
    """Samples/s through LeRobotDataset with 20-step action chunks (before/after ved-data's reading
    fixes, with and without the RGB view, DataLoader 0/2 workers) against RISE's per-sample rebuild."""
    from ved_data.bench.loader import bench_loader_cli

    _show("bench loader", bench_loader_cli(raw, workspace, samples, batch_size), as_json)


@bench_app.command("jobs")
def jobs(
    episodes: int = typer.Option(20, help="Generated episodes."),
    frames: int = typer.Option(12, help="Frames per generated episode."),
    jobs: list[int] = typer.Option([1, 2], "--jobs", help="Worker counts to compare (repeatable)."),
    raw: Optional[Path] = typer.Option(None, help="Use this raw root instead of generating one."),
    engine: str = typer.Option("local", "--engine", help="'ray': also `ingest --engine ray`, its fixed costs and a simulated scaling series."),
    scaling_workers: list[int] = typer.Option([1, 2, 4], "--scaling-workers", help="--engine ray: Ray worker counts of the scaling series (repeatable)."),
    episodes_per_worker: int = typer.Option(8, help="--engine ray: episodes per worker in the scaling series."),
    as_json: bool = JsonOpt,
) -> None:
    """Wall time and peak memory of `ingest --jobs N` (and `--engine ray`), and whether outputs are byte-identical."""
    from ved_data.bench.parallel import bench_jobs

    if engine not in ("local", "ray"):
        raise typer.BadParameter(f"must be 'local' or 'ray', got {engine!r}", param_hint="--engine")
    engines = ("local", "ray") if engine == "ray" else ("local",)
    _show("bench jobs", bench_jobs(episodes, frames, tuple(jobs), raw=raw, engines=engines,
                                   scaling_workers=tuple(scaling_workers), episodes_per_worker=episodes_per_worker), as_json)


@bench_app.command("augment")
def augment(
    dataset: Optional[Path] = typer.Option(None, help="An exported ved-data dataset (default: build one from examples/raw)."),
    samples: int = typer.Option(200),
    as_json: bool = JsonOpt,
) -> None:
    """Milliseconds per augmented sample (the transform alone, not video decoding)."""
    from ved_data.bench.augment import bench_augment_cli

    _show("bench augment", bench_augment_cli(dataset, samples, EXAMPLE_RAW), as_json)


@bench_app.command("deploy")
def deploy(
    repeats: int = typer.Option(30, help="Rounds; each runs every mode once, round-robin."),
    frame: Optional[Path] = typer.Option(None, help="Folder with TUM_color.png / TUM_depth.png (default: tests/data/rgbd_tum_desk)."),
    as_json: bool = JsonOpt,
) -> None:
    """Added latency per 640x480 frame on one core of the live canonicalizer (mask_cer, cer_only) over the plain cloud path, and vs Open3D."""
    from ved_data.bench.deploy import DESK_FRAME_DIR, bench_deploy

    _show("bench deploy", bench_deploy(repeats, frame or DESK_FRAME_DIR), as_json)


@bench_app.command("efr")
def efr(
    train_episodes: int = typer.Option(24, help="Generated training episodes (47 frames each)."),
    val_episodes: int = typer.Option(8, help="Held-out episodes the EFR and the validation error are measured on."),
    steps: int = typer.Option(1000, help="Training steps of each of the two policies."),
    batch_size: int = typer.Option(32),
    pairs: int = typer.Option(20, help="Cue-conflict observations per phase pair (paper N = 20)."),
    seed: int = typer.Option(0),
    variant: str = typer.Option("subtle", "--variant", help="Generated task (docs/policy.md): subtle (nearly fixed layout, a small half-hidden bar, the transport passing under the approach: the CER predicts progress better than the scene) | away (subtle, the transport leading away) | carry (a 4 cm cube anywhere on the table) | tap (only the cube's colour shows progress)."),
    as_json: bool = JsonOpt,
) -> None:
    """EFR per phase pair and validation action error of ved_pointnet trained with and without augmentation."""
    from ved_data.bench.efr import EfrBenchConfig, bench_efr

    config = EfrBenchConfig(train_episodes=train_episodes, val_episodes=val_episodes, steps=steps, batch_size=batch_size, pairs=pairs, seed=seed, task_variant=variant)
    figures = bench_efr(config)
    table = Table(title="bench efr · EFR per phase pair (task phase > CER phase)")
    for column in ("pair", "N", "EFR no aug", "EFR aug"):
        table.add_column(column, justify="left" if column == "pair" else "right")
    for pair, value in figures["efr_no_aug"].items():
        table.add_row(pair, str(figures["efr_n_no_aug"][pair]), f"{value:.2f}", f"{figures['efr_aug'].get(pair, float('nan')):.2f}")
    out.print(table)
    _show("bench efr", {k: v for k, v in figures.items() if not isinstance(v, dict)}, False)
    if as_json:
        print(json.dumps(figures, default=str))


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
