"""The `ved-data` command line: parse, call `ved_data.api`, print one summary.

Thin on purpose: no pipeline logic lives here. Errors are caught once, in `main`, and printed as
one red line: ved-data's own (`VedError`: file, frame, problem), usage errors (unknown command or
option, missing or bad value) and OS errors (path, problem, what to do). No tracebacks.

Exit codes (README): 0 every episode succeeded, 1 nothing succeeded or the command failed,
2 usage error, 3 some episodes failed (the rest succeeded), 130 interrupted.
"""

from __future__ import annotations

import logging
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

import typer
from rich.console import Console
from rich.logging import RichHandler
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ved_data.errors import VedError
from ved_data_cli.engine_options import AddressOpt, EngineOpt, RetriesOpt, ShardsOpt, TaskCpusOpt, TaskMemoryOpt, build_engine
from ved_data.workspace import DEFAULT_WORKSPACE, describe_os_error
from ved_data_cli.input_options import (FormatOpt, FuseCamerasOpt, ReferenceCameraOpt, TopicOpt, camera_selection,
                                        parse_topics)

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_PARTIAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Raw human RGB-D demonstrations → embodiment-canonicalized LeRobot datasets.")
console = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)
logger = logging.getLogger("ved_data.cli")

WorkspaceOpt = typer.Option(DEFAULT_WORKSPACE, "--workspace", "-w", help="Folder for stage artifacts (cache).")
JobsOpt = typer.Option(0, "--jobs", "-j", min=0, help="Episodes processed in parallel processes (default 0 = the number of cores).")
WaitOpt = typer.Option(False, "--wait", help="If another run is writing this workspace, wait for it instead of stopping.")
SetOpt = typer.Option(None, "--set", help="Override a recipe value: section.key=value (repeatable).")


@app.callback()
def _configure(verbose: bool = typer.Option(False, "--verbose", "-v", help="Show debug messages.")) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(message)s",
        handlers=[RichHandler(console=console, show_path=False, show_time=False)],
        force=True,
    )
    for noisy in ("absl", "matplotlib", "PIL", "urllib3", "httpx", "huggingface_hub", "fsspec"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def _jobs(jobs: int) -> int:
    from ved_data.pipeline import default_jobs

    return default_jobs() if jobs <= 0 else jobs


@contextmanager
def _episode_progress(total: int, label: str) -> Iterator:
    """Progress over episodes, shown from the first stage on (so an error before any work, e.g. a
    busy workspace, is one line with no empty progress line before it)."""
    columns = (TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("{task.description}"))
    progress = Progress(*columns, console=console, transient=True)
    task = progress.add_task("", total=total)
    started = False

    def show() -> None:
        nonlocal started
        if not started:
            progress.start()
            started = True

    def advance(report) -> None:
        show()
        progress.update(task, advance=1, description=f"{report.episode} done")

    def stage_started(episode: str, stage: str) -> None:
        show()
        progress.update(task, description=f"{episode}: {stage}")

    try:
        yield advance, stage_started
    finally:
        if started:
            progress.stop()


def _print_run_summary(report) -> None:
    ran, skipped = report.executions(), report.skips()
    from ved_data.stages import STAGE_NAMES

    stages = sorted(set(ran) | set(skipped), key=STAGE_NAMES.index)
    parts = [f"{s}: {ran.get(s, 0)} ran, {skipped.get(s, 0)} cached" for s in stages]
    console.print("[dim]" + " · ".join(parts) + "[/dim]")
    failures = report.failures()
    if failures:
        console.print(f"[bold red]{len(failures)} episode(s) failed:[/bold red]")
        for episode, stage, reason in failures:
            console.print(f"  [red]{episode}[/red] at {stage}: {reason}")


@app.command()
def ingest(
    raw: Path = typer.Argument(..., help="Raw root (one folder per episode, schemas/capture.schema.json), or recordings: .mkv, ROS bags, RealSense, RISE (README: input readers)."),
    task: str = typer.Option(..., "--task", "-t", help="Recipe name in pipelines/ (or a path to a .toml)."),
    workspace: Path = WorkspaceOpt,
    jobs: int = JobsOpt,
    overrides: Optional[list[str]] = SetOpt,
    wait: bool = WaitOpt,
    fmt: Optional[str] = FormatOpt,
    topics: Optional[list[str]] = TopicOpt,
    fuse_cameras: bool = FuseCamerasOpt,
    reference_camera: Optional[str] = ReferenceCameraOpt,
    engine: str = EngineOpt, address: Optional[str] = AddressOpt, task_cpus: float = TaskCpusOpt,
    task_memory: float = TaskMemoryOpt, max_retries: int = RetriesOpt,
) -> None:
    """Validate raw captures and run ingest → hands → masks → frames → actions for every episode."""
    from ved_data import api

    runner = build_engine(engine, _jobs(jobs), address, task_cpus, task_memory, max_retries)
    cameras = camera_selection(fuse_cameras, reference_camera)
    total = api.count_episodes(raw, fmt, cameras)
    with _episode_progress(total, "ingest") as (advance, stage_started):
        report = api.ingest(raw, task, workspace, overrides, _jobs(jobs), advance, stage_started, wait=wait,
                            fmt=fmt, topics=parse_topics(topics), engine=runner, cameras=cameras)
    _print_run_summary(report)
    ok = sum(1 for e in report.episodes if e.failed is None)
    out.print(f"ingested {ok}/{len(report.episodes)} episode(s) into {workspace}")
    raise typer.Exit(_run_exit_code(ok, len(report.episodes)))


def _run_exit_code(succeeded: int, total: int) -> int:
    """0 all succeeded, 1 none did, 3 some did (so scripts and CI see a partial failure)."""
    if succeeded == total:
        return EXIT_OK
    return EXIT_FAILED if succeeded == 0 else EXIT_PARTIAL


@app.command()
def canonicalize(
    cer: Optional[str] = typer.Option(None, "--cer", help="CER design: gripper | tips | pose | position (default: the recipe's)."),
    variant: str = typer.Option("mask+cer", "--variant", help="mask+cer | mask | cer | vanilla (the paper's ablation)."),
    state: str = typer.Option("cer", "--state", help="observation.state: 'cer' (CER pose + width) or 'none'."),
    with_depth: bool = typer.Option(False, "--with-depth", help="Add the canonical depth as a depth video."),
    keep_original_views: bool = typer.Option(False, "--keep-original-views", help="Also store the raw RGB view."),
    with_background: bool = typer.Option(False, "--with-background", help="Also store the CER-free canonical view, so on-the-fly augmentation re-draws the RGB view."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Copy the dataset here (default: <workspace>/lerobot/<repo_id>); must be new, empty or a dataset ved-data wrote."),
    force: bool = typer.Option(False, "--force", help="Replace --output even if it holds files ved-data did not write."),
    repo_id: Optional[str] = typer.Option(None, "--repo-id", help="Dataset repo id (default ved-data/<task>_<variant>_<cer>)."),
    workspace: Path = WorkspaceOpt,
    jobs: int = JobsOpt,
    overrides: Optional[list[str]] = SetOpt,
    wait: bool = WaitOpt,
    engine: str = EngineOpt, address: Optional[str] = AddressOpt, task_cpus: float = TaskCpusOpt,
    task_memory: float = TaskMemoryOpt, max_retries: int = RetriesOpt, export_shards: int = ShardsOpt,
) -> None:
    """Remove the embodiment, add the CER, and export a LeRobot v3 dataset."""
    from ved_data import api
    from ved_data.stages.base import RunOptions

    if state not in ("cer", "none"):
        raise typer.BadParameter(f"must be 'cer' or 'none', got {state!r}", param_hint="--state")
    options = RunOptions(
        cer_design=cer, variant=variant, state=state, with_depth=with_depth,
        keep_original_views=keep_original_views, output=output, repo_id=repo_id, with_background=with_background,
    )
    runner = build_engine(engine, _jobs(jobs), address, task_cpus, task_memory, max_retries, export_shards)
    ws = api.Workspace(workspace)
    total = len(api.raw_episode_folders(ws, api.load_state(ws)))
    try:
        with _episode_progress(total, "canonicalize") as (advance, stage_started):
            result = api.canonicalize(workspace, options, overrides, _jobs(jobs), advance, stage_started,
                                      wait=wait, force_output=force, engine=runner)
    except api.NothingSucceededError as error:
        if error.report is not None:
            _print_run_summary(error.report)
        raise VedError(f"{error.headline}; fix the inputs named above and re-run (failed stages are retried)") from None
    _print_run_summary(result.report)
    s = result.summary
    out.print(f"dataset: {result.dataset_path}")
    console.print(f"[dim]cached export artifact: {s['artifact']}[/dim]")
    out.print(f"repo_id: {s['repo_id']} · episodes: {s['episodes']} · frames: {s['frames']} · fps: {s['fps']}"
              + (f" · clouds subsampled to {s['num_points']} points in {s['frames_subsampled']} frame(s)" if s.get("frames_subsampled") else ""))
    episodes = [e for e in result.report.episodes if not e.episode.startswith("dataset:")]
    raise typer.Exit(_run_exit_code(sum(1 for e in episodes if e.failed is None), len(episodes)))


@app.command()
def status(workspace: Path = WorkspaceOpt) -> None:
    """Episodes × stages: done, stale (inputs or parameters changed), failed (reason), sizes."""
    from ved_data import api

    rows = api.status(workspace)
    table = Table(title=f"ved-data workspace {workspace}")
    for column in ("episode", "stage", "state", "size", "detail"):
        table.add_column(column)
    colours = {"done": "green", "stale": "yellow", "failed": "red", "missing": "dim"}
    for row in rows:
        table.add_row(row.episode, row.stage, f"[{colours.get(row.state, '')}]{row.state}[/]", _human_bytes(row.size_bytes), row.detail)
    out.print(table)


@app.command()
def clean(
    stage: str = typer.Option(..., "--stage", "-s", help="Stage whose cache to drop (with everything that depends on it)."),
    workspace: Path = WorkspaceOpt,
    wait: bool = WaitOpt,
) -> None:
    """Drop a stage's cached artifacts and those of every stage downstream of it."""
    from ved_data import api

    removed = api.clean(workspace, stage, wait)
    out.print(f"removed {len(removed)} artifact folder(s) for stages {', '.join(api.downstream_stages(stage))}")


# Commands that live in their own modules; each defines `register(app)` (kept small and separate).
COMMAND_MODULES = ("bench_cmd", "view_cmd", "push_cmd", "augment_cmd", "diagnose_cmd", "robot_cmd", "convert_cmd")


def _register_command_modules() -> None:
    """Add each command module's commands; one whose imports fail is listed as "not installed, needs X".

    So a missing optional dependency neither hides the command nor breaks the other commands
    (as nerfstudio's CLI does); running it says what to install.
    """
    import importlib

    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"ved_data_cli.{name}")
        except ImportError as error:
            if isinstance(error, ModuleNotFoundError) and error.name == f"ved_data_cli.{name}":
                continue  # the module itself is not part of this install
            _register_unavailable(name.removesuffix("_cmd"), error)
            continue
        module.register(app)


def _register_unavailable(command: str, error: ImportError) -> None:
    needs = error.name or str(error)

    @app.command(command, help=f"(not installed: needs {needs})",
                 context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
    def unavailable() -> None:
        raise VedError(f"`ved-data {command}` is not installed: it needs {needs!r}, which failed to import ({error}); "
                       "re-run scripts/setup.sh or install it into .venv")


_register_command_modules()


def _human_bytes(size: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1024 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return str(size)


def _click_errors() -> tuple[type[BaseException], ...]:
    """Click's usage-error and abort classes: Typer's vendored copy, and click's own if installed."""
    kinds: list[type[BaseException]] = [c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"]
    kinds += [c for c in (getattr(typer, "Abort", None),) if c is not None]
    try:
        import click

        kinds += [click.ClickException, click.exceptions.Abort]
    except ImportError:
        pass
    return tuple(kinds)


def _error_line(message: str, code: int) -> None:
    console.print(f"[bold red]error:[/bold red] {escape(message)}", markup=True, highlight=False)  # paths may hold [...]
    sys.exit(code)


def _usage_line(error: BaseException) -> str:
    """`ved-data ingest: No such option: --bogus (see `ved-data ingest --help`)`."""
    context = getattr(error, "ctx", None)
    command = context.command_path if context is not None else "ved-data"
    message = error.format_message() if hasattr(error, "format_message") else (str(error) or "aborted")
    return f"{command}: {message} (see `{command} --help`)"


def main() -> None:
    """Console-script entry point: the one place errors are turned into a clear message."""
    click_errors = _click_errors()
    try:
        result = app(standalone_mode=False)  # returns typer.Exit's code instead of raising it
    except VedError as error:
        _error_line(str(error), EXIT_FAILED)
    except KeyboardInterrupt:
        console.print("[yellow]interrupted: finished artifacts are kept; re-run to resume[/yellow]")
        sys.exit(EXIT_INTERRUPTED)
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    except OSError as error:  # disk full, permissions, a path that is a file...
        _error_line(describe_os_error(error), EXIT_FAILED)
    except click_errors as error:  # usage errors arrive here in non-standalone mode
        if type(error).__name__ == "Abort":
            sys.exit(EXIT_INTERRUPTED)
        _error_line(_usage_line(error), getattr(error, "exit_code", EXIT_USAGE) or EXIT_USAGE)
    sys.exit(result if isinstance(result, int) else 0)
