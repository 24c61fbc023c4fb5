"""The Ray engine (`--engine ray`): one Ray task per episode and stage chain, on a local or existing cluster.

Ray does the scheduling, retries and transport; ved-data adds nothing of its own there. A task runs
the same `ved_data.pipeline.run_episode` as the local process pool, so cache keys and the atomic
artifact writes are the local ones: a task whose worker dies mid-stage leaves at most a temporary
folder (removed once every task has ended), and its retry (`max_retries`) skips the stages that
finished and redoes the interrupted one, so no artifact is duplicated or half written.

Tasks pass paths and keys, never frames: every node reads and writes the one workspace on a shared
POSIX filesystem (NFS, Lustre; docs/ray.md), which `check_cluster` verifies from every node at
start-up. Each task declares `num_cpus` and `memory`, so Ray packs as many on a node as it holds.
The export runs in shards merged with lerobot's own tools (`ved_data.engines.sharded_export`).
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from ved_data import __version__
from ved_data.engines.sharded_export import MergedExportStage, Shard, export_shard, shard_upstream
from ved_data.errors import VedError
from ved_data.pipeline import EpisodeReport, RunReport, StageOutcome, record_failure, run_episode, run_stage, sweep_leftovers
from ved_data.prefetch import FRAME_THREADS_ENV
from ved_data.recipe import Recipe
from ved_data.stages import STAGES, stage_by_name
from ved_data.stages.base import RunOptions
from ved_data.workspace import TMP_MARKER, Workspace, owned_by_live_run, temporary_name

logger = logging.getLogger(__name__)

INSTALL_HINT = ("`--engine ray` needs Ray, an optional extra: pip install 'ved-data[ray]' "
                "(in a clone: .venv/bin/python -m uv sync --extra ray, which scripts/setup.sh does)")
PROBE_NAME = "shared-storage-probe"
PROBE_TIMEOUT_S = 300.0
"""How long the start-up check waits for a task on every node (a cold node starts a worker first)."""


class EngineUnavailableError(VedError):
    """The engine asked for is not installed."""


class ClusterError(VedError):
    """The cluster cannot run this workspace (storage not shared, other code, too small)."""


def import_ray():
    try:
        import ray
    except ImportError as error:
        raise EngineUnavailableError(f"{INSTALL_HINT} ({error})") from None
    return ray


@dataclass(frozen=True)
class RayEngine:
    """How to run on Ray. `address` None starts a local cluster (with `local_cpus`, default all cores);
    "auto" or "HOST:PORT" joins an existing one (`ray start --head`)."""

    address: str | None = None
    num_cpus: float = 1.0
    """CPUs Ray reserves for each task (fractions pack several tasks on one core)."""
    memory_gb: float = 2.0
    """Memory Ray reserves for each task (a scheduling reservation; Ray's memory monitor kills beyond)."""
    max_retries: int = 3
    """Retries of a task whose worker process died (killed, crashed, node lost); not of failed stages."""
    export_shards: int = 0
    """Shards the export is cut into (0: one per task slot of the cluster, at most one per episode)."""
    local_cpus: int | None = None

    @contextmanager
    def session(self, ws: Workspace, raw_root: Path) -> Iterator["RayRun"]:
        """Connect to (or start) the cluster, check it from every node, and shut down what was started."""
        ray = import_ray()
        started = not ray.is_initialized()
        if started:
            began = time.perf_counter()
            ray.init(address=self.address, num_cpus=self.local_cpus if self.address is None else None,
                     include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
            logger.info("ray: cluster ready in %.1f s (%s)", time.perf_counter() - began,
                        _describe_resources(ray.cluster_resources()))
        try:
            check_cluster(ray, Path(os.path.abspath(ws.root)), Path(os.path.abspath(raw_root)), self)
            yield RayRun(self, ray)
        finally:
            if started:
                ray.shutdown()


def _describe_resources(resources: dict[str, float]) -> str:
    return f"{resources.get('CPU', 0):g} CPUs, {resources.get('memory', 0) / 2**30:.1f} GB memory"


@dataclass
class RayRun:
    """The engine within a session: what a command calls (the same methods as `LocalEngine`)."""

    engine: RayEngine
    ray: Any
    _remote: dict[str, Any] = field(default_factory=dict)

    def _task(self, function: Callable) -> Any:
        name = function.__name__
        if name not in self._remote:
            # A task's stages run their frames on as many threads as the CPUs it holds (ved_data.prefetch).
            frame_threads = str(max(1, int(self.engine.num_cpus)))
            self._remote[name] = self.ray.remote(
                num_cpus=self.engine.num_cpus, memory=int(self.engine.memory_gb * 2**30),
                max_retries=self.engine.max_retries, retry_exceptions=False,
                runtime_env={"env_vars": {FRAME_THREADS_ENV: frame_threads}},
            )(function)
        return self._remote[name]

    def run_episodes(
        self,
        ws: Workspace,
        episode_folders: Sequence[Path],
        stage_names: Sequence[str],
        recipe: Recipe,
        options: RunOptions,
        on_episode_done: Callable[[EpisodeReport], None] | None = None,
        on_stage: Callable[[str, str], None] | None = None,
    ) -> RunReport:
        """One task per episode; results arrive as tasks finish (progress), in name order at the end."""
        ws = Workspace(Path(os.path.abspath(ws.root)))
        ws.root.mkdir(parents=True, exist_ok=True)
        sweep_leftovers(ws)
        task = self._task(run_episode)
        pending = {task.remote(ws.root, Path(os.path.abspath(f)), tuple(stage_names), recipe, options): Path(f)
                   for f in episode_folders}
        results: dict[str, EpisodeReport] = {}
        for folder, outcome in self._as_completed(pending):
            result = outcome if isinstance(outcome, EpisodeReport) else _crashed_episode(ws, folder.name, stage_names, outcome, self.engine)
            results[result.episode] = result
            if on_episode_done:
                on_episode_done(result)
        sweep_leftovers(ws)  # every task has ended: what is left was a killed worker's
        return RunReport([results[k] for k in sorted(results)])

    def _as_completed(self, pending: dict[Any, Any]) -> Iterator[tuple[Any, Any]]:
        """(what was submitted, its result or the Ray error that ended it) as tasks finish.

        A stage's own failure is in the result; an error raised by ved-data's code in a task (say,
        the disk filled up) is raised here, after cancelling the rest, as the process pool does.
        """
        ray = self.ray
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                ref = done[0]
                item = pending.pop(ref)
                try:
                    yield item, ray.get(ref)
                except ray.exceptions.RayTaskError as error:
                    raise error.as_instanceof_cause() from None
                except ray.exceptions.RayError as error:  # the worker or node died more than max_retries times
                    yield item, error
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def export(
        self, ws: Workspace, dataset_name: str, recipe: Recipe, options: RunOptions, upstream: dict[str, tuple[Path, str]]
    ) -> StageOutcome:
        """The export in shards on the cluster, merged here; skipped when the export's key is cached.

        One shard (one episode, or a one-slot cluster) is the plain export stage, run as one task.
        """
        ws = Workspace(Path(os.path.abspath(ws.root)))
        root = ws.dataset_stage_root(dataset_name, "export")
        episodes = {key.split("/")[0] for key in upstream}
        count = self.engine.export_shards or max(1, int(self.ray.cluster_resources().get("CPU", 1) // self.engine.num_cpus))
        count = min(count, len(episodes))

        def run_shards(shards: list[Shard], upstream: dict[str, tuple[Path, str]]) -> list[StageOutcome]:
            task = self._task(export_shard)
            refs = {task.remote(ws.root, dataset_name, recipe, options, shard_upstream(upstream, shard),
                                shard.first_frame_index): index for index, shard in enumerate(shards)}
            outcomes: dict[int, StageOutcome] = {}
            for index, outcome in self._as_completed(refs):
                outcomes[index] = outcome if isinstance(outcome, StageOutcome) else StageOutcome(
                    "export-shard", "failed", reason=_crash_reason(outcome, self.engine))
            return [outcomes[i] for i in range(len(shards))]

        if count <= 1:
            outcome = _export_in_one_task(self, ws, root, recipe, options, upstream)
        else:
            outcome = run_stage(MergedExportStage(count, run_shards), ws, root, recipe, options, upstream, None, None)
        sweep_leftovers(ws)
        return outcome


def _export_in_one_task(run: RayRun, ws: Workspace, root: Path, recipe: Recipe, options: RunOptions,
                        upstream: dict[str, tuple[Path, str]]) -> StageOutcome:
    """The unsharded export stage as one task (byte-identical to the local engine's export)."""
    task = run._task(run_stage)
    ref = task.remote(stage_by_name("export"), ws, root, recipe, options, upstream, None, None)
    [(_, outcome)] = list(run._as_completed({ref: None}))
    if isinstance(outcome, StageOutcome):
        return outcome
    return StageOutcome("export", "failed", reason=_crash_reason(outcome, run.engine))


def _crash_reason(error: Exception, engine: RayEngine) -> str:
    kind = type(error).__name__
    if kind == "OutOfMemoryError":
        return (f"Ray's memory monitor killed the worker (more than {engine.memory_gb:g} GB reserved per task?); "
                "raise --task-memory so that fewer tasks share a node")
    first_line = str(error).strip().splitlines()[0] if str(error).strip() else kind
    return f"the Ray worker died {engine.max_retries + 1} time(s) ({kind}: {first_line}); see the worker logs under /tmp/ray/session_latest/logs"


def _crashed_episode(ws: Workspace, episode: str, stage_names: Sequence[str], error: Exception,
                     engine: RayEngine) -> EpisodeReport:
    """The report of an episode whose task never returned, at the stage it was writing (recorded
    for `ved-data status` like any failure, under that stage's key; the next run retries it)."""
    reason = _crash_reason(error, engine)
    written = _stage_being_written(ws, episode)
    if written is None:
        return EpisodeReport(episode, [StageOutcome(stage_names[0], "failed", reason=reason)])
    stage, key = written
    record_failure(ws, episode, stage_by_name(stage), key, reason)
    return EpisodeReport(episode, [StageOutcome(stage, "failed", key, reason=reason)])


def _stage_being_written(ws: Workspace, episode: str) -> tuple[str, str] | None:
    """(stage, key) of the temporary artifact folder a dead worker left for `episode`, if any."""
    folder = ws.episode_dir(episode)
    for stage in STAGES:
        root = folder / stage.name
        leftovers = sorted(p.name for p in root.iterdir() if TMP_MARKER in p.name) if root.is_dir() else []
        if leftovers:
            return stage.name, leftovers[0].split(TMP_MARKER)[0]
    return None


# --- start-up check -------------------------------------------------------------------------


@dataclass(frozen=True)
class NodeView:
    """What one node sees: the probe file's content, the raw root, its ved-data code."""

    node: str
    host: str
    probe: str | None
    raw_root_found: bool
    code: dict[str, Any]


def code_identity() -> dict[str, Any]:
    """ved-data's version and every stage's version: nodes that differ would key different outputs alike."""
    return {"ved_data": __version__, "python": f"{sys.version_info[0]}.{sys.version_info[1]}",
            "stages": {stage.name: stage.version for stage in STAGES}}


def look_from_node(node: str, probe_file: str, raw_root: str) -> NodeView:
    """Run on each node: read the probe file and look for the raw root (no resources reserved)."""
    try:
        probe = Path(probe_file).read_text()
    except OSError:
        probe = None
    return NodeView(node, socket.gethostname(), probe, Path(raw_root).is_dir(), code_identity())


def storage_problems(views: Sequence[NodeView], probe_file: Path, token: str, raw_root: Path) -> list[str]:
    """One line per node that does not see this workspace, the raw root, or runs other ved-data code."""
    here = code_identity()
    problems = []
    for view in views:
        where = f"node {view.node} ({view.host})"
        if view.probe is None:
            problems.append(f"{where} does not see the workspace {probe_file.parent} (no {probe_file.name} there)")
        elif view.probe != token:
            problems.append(f"{where} sees another folder at {probe_file.parent} (its {probe_file.name} differs)")
        if not view.raw_root_found:
            problems.append(f"{where} does not see the raw root {raw_root}")
        if view.code != here:
            problems.append(f"{where} runs other ved-data code ({view.code}) than this machine ({here})")
    return problems


def check_cluster(ray, ws_root: Path, raw_root: Path, engine: RayEngine) -> None:
    """Fail with one message unless every node sees this workspace and raw root and runs this code,
    and some node can hold one task's reservation."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n for n in ray.nodes() if n.get("Alive")]
    fits = [n for n in nodes if n["Resources"].get("CPU", 0) >= engine.num_cpus
            and n["Resources"].get("memory", 0) >= engine.memory_gb * 2**30]
    if not fits:
        raise ClusterError(f"no node of the Ray cluster can hold one task ({engine.num_cpus:g} CPUs, {engine.memory_gb:g} GB "
                           f"memory; the largest has {_describe_resources(max((n['Resources'] for n in nodes), key=lambda r: r.get('CPU', 0), default={}))}): "
                           "lower --task-cpus / --task-memory")
    ws_root.mkdir(parents=True, exist_ok=True)
    for stale in ws_root.glob(f"{PROBE_NAME}{TMP_MARKER}*"):  # from a driver killed during its check
        if not owned_by_live_run(stale.name):
            stale.unlink(missing_ok=True)
    probe_file = ws_root / temporary_name(PROBE_NAME)
    token = uuid.uuid4().hex
    probe_file.write_text(token)
    try:
        look = ray.remote(num_cpus=0, max_retries=engine.max_retries)(look_from_node)
        refs = [look.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                .remote(n["NodeManagerAddress"], str(probe_file), str(raw_root)) for n in nodes]
        try:
            views = ray.get(refs, timeout=PROBE_TIMEOUT_S)
        except ray.exceptions.GetTimeoutError:
            raise ClusterError(f"the Ray cluster ran no task on every node within {PROBE_TIMEOUT_S:.0f} s; "
                               "check `ray status`") from None
    finally:
        probe_file.unlink(missing_ok=True)
    raise_storage_problems(views, probe_file, token, raw_root)
    logger.info("ray: %d node(s) see the workspace %s", len(views), ws_root)


def raise_storage_problems(views: Sequence[NodeView], probe_file: Path, token: str, raw_root: Path) -> None:
    problems = storage_problems(views, probe_file, token, raw_root)
    if problems:
        raise ClusterError("; ".join(problems) + ". Every node must mount the workspace and the raw root at the same "
                           "path on one shared filesystem (NFS, Lustre; see docs/ray.md) and run the same ved-data")
