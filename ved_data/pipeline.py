"""Running stages over episodes: cache keys, skip/run decisions, failures, parallel episodes.

The runner is separate from the stages (as datatrove separates executors from steps): the same
`run_episode` serves the in-process loop and the process pool behind `--jobs`. For each episode it
walks the stages in dependency order (`execution_order`); a stage whose completed artifact has the current key is skipped, any
other is run into a temporary folder and swapped in. A `VedError` stops that episode only; it is
recorded beside the artifacts (and shown by `ved-data status`), logged with its reason, and the run
goes on. A failure is never trusted as a cache: the next run tries that stage again (the input
may have been fixed, or the failure may have come from the machine, not the data). A full disk
stops the whole run (`DiskFullError`): nothing more could be written anyway.
"""

from __future__ import annotations

import errno
import graphlib
import logging
import multiprocessing
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

from ved_data.capture import RawEpisode, open_episode
from ved_data import artifacts
from ved_data.errors import VedError
from ved_data.prefetch import FRAME_THREADS_ENV, frame_threads
from ved_data.recipe import Recipe
from ved_data.stages import STAGES, stage_by_name
from ved_data.stages.base import RunOptions, Stage, StageContext
from ved_data.workspace import (
    Workspace,
    atomic_artifact,
    describe_os_error,
    read_manifest,
    remove_leftovers,
    write_json_atomic,
)

logger = logging.getLogger(__name__)

INGEST_STAGES = ("ingest", "hands", "masks", "frames", "actions")
CANONICAL_STAGES = ("canonical",)


def execution_order(stages: Sequence[Stage]) -> tuple[Stage, ...]:
    """The stages sorted so that each runs after every stage in its `depends_on` (ties: declaration order).

    Derived from the declared dependencies rather than trusted from the order of a tuple, so adding a
    stage means declaring what it reads; an unknown dependency or a cycle fails at import, naming them.
    """
    names = [stage.name for stage in stages]
    for stage in stages:
        unknown = [dep for dep in stage.depends_on if dep not in names]
        if unknown:
            raise ValueError(f"stage {stage.name!r} depends on unknown stage(s) {', '.join(unknown)}; stages are {', '.join(names)}")
    sorter = graphlib.TopologicalSorter({stage.name: stage.depends_on for stage in stages})
    try:
        sorter.prepare()
    except graphlib.CycleError as error:
        raise ValueError(f"stage dependencies form a cycle: {' -> '.join(error.args[1])}") from error
    order: list[str] = []
    while sorter.is_active():
        ready = sorted(sorter.get_ready(), key=names.index)
        order.extend(ready)
        sorter.done(*ready)
    return tuple(stages[names.index(name)] for name in order)


#: The per-episode stages in the order a run walks them (from `depends_on`).
EPISODE_STAGE_ORDER: tuple[Stage, ...] = tuple(s for s in execution_order(STAGES) if s.per_episode)


@dataclass
class StageOutcome:
    stage: str
    status: str  # "ran" | "skipped" | "failed" | "blocked"
    key: str | None = None
    seconds: float = 0.0
    reason: str | None = None
    counters: dict[str, int] = field(default_factory=dict)
    path: Path | None = None


@dataclass
class EpisodeReport:
    episode: str
    outcomes: list[StageOutcome] = field(default_factory=list)

    @property
    def failed(self) -> StageOutcome | None:
        return next((o for o in self.outcomes if o.status == "failed"), None)

    def artifact(self, stage: str) -> tuple[Path, str] | None:
        """(folder, key) of the stage's artifact this run used or made, if it has one."""
        outcome = next((o for o in self.outcomes if o.stage == stage and o.status in ("ran", "skipped")), None)
        return (outcome.path, outcome.key) if outcome is not None and outcome.path is not None else None


@dataclass
class RunReport:
    """What one command did: per episode and stage, ran / skipped / failed."""

    episodes: list[EpisodeReport] = field(default_factory=list)

    def executions(self) -> Counter:
        """How many times each stage actually ran (the measure tests use, not wall time)."""
        return Counter(o.stage for e in self.episodes for o in e.outcomes if o.status == "ran")

    def skips(self) -> Counter:
        return Counter(o.stage for e in self.episodes for o in e.outcomes if o.status == "skipped")

    def failures(self) -> list[tuple[str, str, str]]:
        return [(e.episode, f.stage, f.reason or "") for e in self.episodes if (f := e.failed) is not None]

    def merge(self, other: "RunReport") -> "RunReport":
        self.episodes.extend(other.episodes)
        return self


class DiskFullError(VedError):
    """The workspace's disk is full: the run stops (every further write would fail the same way)."""


NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def record_failure(ws: Workspace, episode: str, stage: Stage, key: str, reason: str) -> None:
    try:
        write_json_atomic(ws.failure_file(episode, stage.name), {"stage": stage.name, "key": key, "reason": reason})
    except OSError as error:  # e.g. the disk that just filled up; the failure is still reported
        logger.debug("could not record the failure of %s/%s: %s", episode, stage.name, error)


def _raw_files_moved(stage: Stage, artifact_dir: Path, episode: RawEpisode | None) -> bool:
    """Whether a cached ingest artifact lists raw frames at other paths than the episode's own.

    The ingest key fingerprints the raw files' content (names, sizes, times), not where they lie,
    so a moved raw root finds its ingest artifact cached; the paths in that artifact's frame table
    (which later stages read) must then be re-pointed before anything downstream uses them.
    """
    if stage.name != "ingest" or episode is None:
        return False
    try:
        stored = artifacts.load_table(artifact_dir / artifacts.FRAMES_TABLE)["color_path"]
    except (OSError, KeyError, ValueError):
        return True
    return [str(p) for p in stored] != [str(p) for p in episode.color_paths]


def _clear_failure(ws: Workspace, episode: str, stage: Stage) -> None:
    ws.failure_file(episode, stage.name).unlink(missing_ok=True)


def run_stage(
    stage: Stage,
    ws: Workspace,
    stage_root: Path,
    recipe: Recipe,
    options: RunOptions,
    upstream: dict[str, tuple[Path, str]],
    episode: RawEpisode | None,
    failure_owner: str | None,
) -> StageOutcome:
    """Run one stage unless an artifact with its cache key exists; record a failure beside it."""
    key = stage.cache_key(recipe, options, {name: k for name, (_, k) in upstream.items()}, episode)
    artifact_dir = stage_root / key
    manifest = read_manifest(artifact_dir)
    if manifest is not None and manifest.get("key") == key:
        if not _raw_files_moved(stage, artifact_dir, episode):
            return StageOutcome(stage.name, "skipped", key, path=artifact_dir, counters=manifest.get("counters", {}))
        logger.info("%s: raw frames are now under %s (same content, new place); re-pointing the ingest artifact",
                    failure_owner, episode.folder if episode else "?")
    started = time.perf_counter()
    try:
        with atomic_artifact(artifact_dir) as tmp:
            ctx = StageContext(
                recipe=recipe,
                options=options,
                output=tmp,
                inputs={name: path for name, (path, _) in upstream.items()},
                episode=episode,
            )
            stage.run(ctx)
            seconds = time.perf_counter() - started
            write_json_atomic(
                tmp / "manifest.json",
                {
                    "stage": stage.name,
                    "version": stage.version,
                    "key": key,
                    "params": stage.params(recipe, options),
                    "upstream": {name: k for name, (_, k) in upstream.items()},
                    "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
                    "counters": dict(ctx.counters),
                    "seconds": round(seconds, 3),
                    "files": sorted(p.name for p in tmp.iterdir()),
                },
            )
    except (VedError, OSError) as error:
        if isinstance(error, OSError) and error.errno in NO_SPACE:
            raise DiskFullError(describe_os_error(error)) from error
        reason = describe_os_error(error) if isinstance(error, OSError) else str(error)
        logger.warning("%s: stage %s failed: %s", failure_owner or stage_root.parent.name, stage.name, reason)
        if failure_owner is not None:
            record_failure(ws, failure_owner, stage, key, reason)
        return StageOutcome(stage.name, "failed", key, time.perf_counter() - started, reason)
    if failure_owner is not None:
        _clear_failure(ws, failure_owner, stage)
    return StageOutcome(stage.name, "ran", key, seconds, path=artifact_dir, counters=dict(ctx.counters))


def run_episode(
    ws_root: Path,
    episode_folder: Path,
    stage_names: Sequence[str],
    recipe: Recipe,
    options: RunOptions,
    on_stage: Callable[[str, str], None] | None = None,
) -> EpisodeReport:
    """Run `stage_names` (and whatever they need that is stale) for one episode. Process-pool safe.

    `on_stage(episode, stage)` is called before each stage is checked (progress display; serial runs).
    """
    ws = Workspace(ws_root)
    name = Path(episode_folder).name
    report = EpisodeReport(name)
    try:
        episode = open_episode(Path(episode_folder))
    except VedError as error:
        ingest = stage_by_name("ingest")
        logger.warning("%s: cannot be opened: %s", name, error)
        record_failure(ws, name, ingest, "unopenable", str(error))
        report.outcomes.append(StageOutcome("ingest", "failed", reason=str(error)))
        return report
    keys: dict[str, tuple[Path, str]] = {}
    needed = _with_dependencies(stage_names)
    for stage in (s for s in EPISODE_STAGE_ORDER if s.name in needed):
        upstream = {dep: keys[dep] for dep in stage.depends_on}
        if on_stage is not None:
            on_stage(name, stage.name)
        outcome = run_stage(stage, ws, ws.stage_root(name, stage.name), recipe, options, upstream, episode, name)
        report.outcomes.append(outcome)
        if outcome.status == "failed":
            for rest in (s for s in EPISODE_STAGE_ORDER if s.name in needed and s.name not in keys and s is not stage):
                report.outcomes.append(StageOutcome(rest.name, "blocked", reason=f"{stage.name} failed"))
            break
        keys[stage.name] = (outcome.path, outcome.key or "")
    return report


def _with_dependencies(stage_names: Iterable[str]) -> set[str]:
    needed: set[str] = set()
    pending = list(stage_names)
    while pending:
        name = pending.pop()
        if name in needed:
            continue
        needed.add(name)
        pending.extend(stage_by_name(name).depends_on)
    return needed


WORKER_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _single_threaded_workers(jobs: int):
    """Worker processes get one BLAS/OpenMP thread each: the parallelism is the processes; and
    their stages' frame threads (`ved_data.prefetch.frame_threads`) share the CPUs between the `jobs`.

    Measured here: with 2 workers each starting a multi-threaded BLAS on 2 cores, the mask stage's
    small matrix products slowed by more than 10x (threads spinning against each other).
    Spawned children inherit the environment, so it is set around the pool and restored after.
    """
    saved = {name: os.environ.get(name) for name in (*WORKER_THREAD_VARIABLES, FRAME_THREADS_ENV)}
    for name in WORKER_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    os.environ.setdefault(FRAME_THREADS_ENV, str(frame_threads(jobs)))
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def sweep_leftovers(ws: Workspace) -> int:
    """Remove the temporary folders an interrupted run (or a killed worker) left; returns how many.

    Called by a run that holds the workspace lock, before it starts work (and by the Ray engine
    again once every task has ended, for the folders of workers killed during the run).
    """
    swept = remove_leftovers(ws.episodes_root) + remove_leftovers(ws.datasets_root)
    if swept:
        logger.info("removed %d temporary folder(s) left by an interrupted run", swept)
    return swept


def default_jobs() -> int:
    return max(1, os.cpu_count() or 1)


def run_episodes(
    ws: Workspace,
    episode_folders: Sequence[Path],
    stage_names: Sequence[str],
    recipe: Recipe,
    options: RunOptions,
    jobs: int = 1,
    on_episode_done: Callable[[EpisodeReport], None] | None = None,
    on_stage: Callable[[str, str], None] | None = None,
) -> RunReport:
    """Run the per-episode stages over many episodes, in `jobs` processes (1 = in this process).

    Peak memory is bounded by `jobs` (each worker holds one episode at a time), not by the number
    of episodes. One failing episode never stops the others.
    """
    ws.root.mkdir(parents=True, exist_ok=True)
    sweep_leftovers(ws)
    report = RunReport()
    results: dict[str, EpisodeReport] = {}
    if jobs <= 1 or len(episode_folders) <= 1:
        for folder in episode_folders:
            result = run_episode(ws.root, folder, stage_names, recipe, options, on_stage)
            results[result.episode] = result
            if on_episode_done:
                on_episode_done(result)
    else:
        context = multiprocessing.get_context("spawn")
        with _single_threaded_workers(jobs), ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            futures = [pool.submit(run_episode, ws.root, f, stage_names, recipe, options) for f in episode_folders]
            for future in as_completed(futures):
                result = future.result()
                results[result.episode] = result
                if on_episode_done:
                    on_episode_done(result)
    report.episodes = [results[k] for k in sorted(results)]
    return report
