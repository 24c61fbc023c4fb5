"""What each `ved-data` command does, as plain functions (the CLI only parses and calls these).

`ingest` remembers the raw root and the recipe in the workspace, so `canonicalize` and `status`
need only `--workspace`. Both run the cached stage chain: stages whose inputs and parameters are
unchanged are skipped, so re-running a command costs only the validation of its cache keys.
Commands that write (`ingest`, `canonicalize`, `clean`) hold the workspace lock while they run;
`status` only reads.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ved_data import __version__
from ved_data.capture import RawEpisode, discover_episodes
from ved_data.engines import Engine, LocalEngine
from ved_data.errors import VedError
from ved_data.pipeline import (
    CANONICAL_STAGES,
    EPISODE_STAGE_ORDER,
    INGEST_STAGES,
    EpisodeReport,
    RunReport,
)
from ved_data.recipe import Recipe, load_recipe, recipe_from_dict
from ved_data.stages import check_recipe, stage_by_name
from ved_data.stages.base import RunOptions
from ved_data.workspace import (
    TMP_MARKER,
    Workspace,
    check_workspace_path,
    is_dataset_dir,
    read_json,
    read_manifest,
    repo_id_parts,
    show_dataset_at,
    workspace_lock,
    write_json_atomic,
)

if TYPE_CHECKING:
    from ved_data.readers.base import CameraSelection

logger = logging.getLogger(__name__)


@dataclass
class WorkspaceState:
    """`workspace.json`: what `ingest` was run on, so later commands need only the workspace."""

    raw_root: Path
    recipe: Recipe
    ved_data_version: str = __version__

    def to_dict(self) -> dict[str, Any]:
        return {
            "raw_root": str(self.raw_root),
            "recipe": self.recipe.model_dump(mode="json"),
            "ved_data_version": self.ved_data_version,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "WorkspaceState":
        return cls(
            raw_root=Path(data["raw_root"]),
            recipe=recipe_from_dict(data["recipe"], source="workspace.json"),
            ved_data_version=data.get("ved_data_version", "unknown"),
        )


class NothingSucceededError(VedError):
    """Every episode failed; `report` says where and why (the message lists the reasons too)."""

    def __init__(self, message: str, report: RunReport | None = None):
        reasons = "; ".join(f"{ep} at {stage}: {reason}" for ep, stage, reason in (report.failures() if report else []))
        super().__init__(f"{message} ({reasons})" if reasons else message)
        self.headline = message
        self.report = report


def load_state(ws: Workspace) -> WorkspaceState:
    check_workspace_path(ws.root)
    if not ws.state_file.is_file():
        raise VedError(f"{ws.root}: not a ved-data workspace yet; run `ved-data ingest RAW --task TASK` first")
    return WorkspaceState.from_dict(read_json(ws.state_file))


def apply_overrides(recipe: Recipe, overrides: list[str] | None) -> Recipe:
    """Apply `section.key=value` overrides (value parsed as TOML, e.g. `cloud.voxel_size=0.01`)."""
    if not overrides:
        return recipe
    import tomllib

    data = recipe.model_dump(mode="json")
    for item in overrides:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise VedError(f"override {item!r} must look like section.key=value (e.g. cloud.voxel_size=0.01)")
        dotted, raw_value = item.split("=", 1)
        section, key = dotted.split(".", 1)
        try:
            value = tomllib.loads(f"v = {raw_value}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw_value
        data.setdefault(section, {})[key] = value
    return recipe_from_dict(data, source="--set overrides")


def ingest(
    raw_root: Path,
    task: str,
    workspace: Path,
    overrides: list[str] | None = None,
    jobs: int = 1,
    on_episode_done: Callable[[EpisodeReport], None] | None = None,
    on_stage: Callable[[str, str], None] | None = None,
    wait: bool = False,
    fmt: str | None = None,
    topics: dict[str, str] | None = None,
    engine: Engine | None = None,
    cameras: CameraSelection | None = None,
) -> RunReport:
    """Run ingest → hands → masks → frames → actions for every episode under `raw_root`.

    The raw root is stored absolute; ingesting a moved raw root into the same workspace finds the
    work cached (the keys follow the content) and re-points the stored frame paths. A recording
    in another format (`ved_data.readers`, detected or `fmt`) is first converted into the
    project's layout inside the workspace, which then serves as the raw root; a recording that
    cannot be converted fails as its episode's ingest, and the others go on. `engine` says where
    episodes run (default: this machine, `jobs` processes; `RayEngine` for a cluster). `cameras`
    (`CameraSelection(fuse=True)`): a multi-camera recording becomes one episode with extra cameras.
    """
    from ved_data.readers import resolve_format
    from ved_data.readers.folder import FORMAT as FOLDER_FORMAT

    ws = Workspace(Path(workspace))
    raw_root = Path(os.path.abspath(raw_root))
    recipe = apply_overrides(load_recipe(task), overrides)
    check_recipe(recipe)
    reader_format = resolve_format(raw_root, fmt)
    folders = discover_episodes(raw_root) if reader_format.name == FOLDER_FORMAT else []
    with workspace_lock(ws.root, "ingest", wait):
        failed: list[EpisodeReport] = []
        if reader_format.name != FOLDER_FORMAT:
            raw_root, folders, failed = _convert_into_workspace(ws, raw_root, reader_format.name, topics, jobs, cameras)
        if ws.state_file.is_file():
            previous = Path(read_json(ws.state_file).get("raw_root", ""))
            if previous != raw_root:
                logger.info("raw root changed from %s to %s; unchanged episodes stay cached", previous, raw_root)
        write_json_atomic(ws.state_file, WorkspaceState(raw_root, recipe).to_dict())
        logger.info("ingest: %d episode(s) from %s, task %s", len(folders), raw_root, recipe.task.name)
        with (engine or LocalEngine(jobs)).session(ws, raw_root) as runner:
            report = runner.run_episodes(ws, folders, INGEST_STAGES, recipe, RunOptions(), on_episode_done, on_stage)
        for episode in failed:
            if on_episode_done:
                on_episode_done(episode)
        report.episodes = sorted(report.episodes + failed, key=lambda e: e.episode)
        return report


CONVERTED_DIR = "converted"


def converted_root(ws: Workspace, source: Path, fmt: str) -> Path:
    """Where recordings of `source` are converted: one folder per input, named by format and path."""
    import hashlib

    digest = hashlib.sha256(str(source).encode()).hexdigest()[:10]
    return ws.root / CONVERTED_DIR / f"{fmt}-{source.stem}-{digest}"


def _convert_into_workspace(ws: Workspace, source: Path, fmt: str, topics: dict[str, str] | None, jobs: int = 1,
                            cameras: CameraSelection | None = None) -> tuple[Path, list[Path], list[EpisodeReport]]:
    """Convert `source`'s recordings into the workspace; (raw root, episode folders, failed episodes)."""
    from ved_data.pipeline import StageOutcome
    from ved_data.pipeline import record_failure  # the same failure file a stage writes
    from ved_data.readers.convert import convert_input

    root = converted_root(ws, source, fmt)
    result = convert_input(source, root, fmt, topics, prune=True, jobs=jobs, cameras=cameras)
    failed = []
    for name, reason in result.failures:
        record_failure(ws, name, stage_by_name("ingest"), "unconvertible", reason)
        failed.append(EpisodeReport(name, [StageOutcome("ingest", "failed", reason=reason)]))
    logger.info("%s: %d recording(s) converted, %d unchanged, %d failed", source, len(result.converted),
                len(result.current), len(result.failures))
    return root, result.folders, failed


def count_episodes(raw_root: Path, fmt: str | None = None, cameras: CameraSelection | None = None) -> int:
    """How many episodes `ingest` will run over `raw_root` (for its progress bar)."""
    from ved_data.readers import resolve_format

    reader_format = resolve_format(Path(raw_root), fmt)
    if cameras is not None and cameras.fuse and reader_format.multi_camera is not None:
        return len(reader_format.multi_camera.sources(Path(raw_root)))
    return len(reader_format.sources(Path(raw_root)))


def raw_episode_folders(ws: Workspace, state: WorkspaceState) -> list[Path]:
    """The episodes under the raw root `ingest` recorded; one line saying what to do if it moved."""
    if not state.raw_root.is_dir():
        raise VedError(f"{state.raw_root}: the raw root recorded by `ved-data ingest` is gone; if you moved it, "
                       f"run `ved-data ingest NEW_PATH --task {state.recipe.task.name} -w {ws.root}` "
                       "(finished work stays cached)")
    return discover_episodes(state.raw_root)


def default_dataset_name(recipe: Recipe, options: RunOptions) -> str:
    design = options.cer_design or recipe.cer.design
    return f"{recipe.task.name}_{options.variant.replace('+', '_')}_{design}"


@dataclass
class CanonicalizeResult:
    report: RunReport
    dataset_path: Path | None
    summary: dict[str, Any]


def canonicalize(
    workspace: Path,
    options: RunOptions,
    overrides: list[str] | None = None,
    jobs: int = 1,
    on_episode_done: Callable[[EpisodeReport], None] | None = None,
    on_stage: Callable[[str, str], None] | None = None,
    wait: bool = False,
    force_output: bool = False,
    engine: Engine | None = None,
) -> CanonicalizeResult:
    """Run canonical (and anything stale before it) per episode, then export one LeRobot dataset.

    When no episode makes it through, `NothingSucceededError` carries the report (and the reasons).
    `--output` must be empty, absent, or a dataset ved-data wrote (`force_output` replaces anything).
    """
    ws = Workspace(Path(workspace))
    state = load_state(ws)
    recipe = apply_overrides(state.recipe, overrides)
    check_recipe(recipe)
    output = Path(os.path.abspath(options.output)) if options.output is not None else None
    if output is not None:
        check_output(output, force_output)
    folders = raw_episode_folders(ws, state)
    with workspace_lock(ws.root, "canonicalize", wait), (engine or LocalEngine(jobs)).session(ws, state.raw_root) as runner:
        return _canonicalize_locked(ws, folders, recipe, options, output, runner, on_episode_done, on_stage)


def _canonicalize_locked(ws, folders, recipe, options, output, runner, on_episode_done, on_stage) -> CanonicalizeResult:
    report = runner.run_episodes(ws, folders, CANONICAL_STAGES, recipe, options, on_episode_done, on_stage)
    done = [e for e in report.episodes if e.failed is None and e.artifact("canonical") is not None]
    if not done:
        raise NothingSucceededError("no episode made it through canonicalization", report)
    dataset_name = options.dataset_name or default_dataset_name(recipe, options)
    upstream = {f"{e.episode}/{stage}": e.artifact(stage) for e in done for stage in ("ingest", "actions", "canonical")}
    if on_stage is not None:
        on_stage(dataset_name, "export")
    outcome = runner.export(ws, dataset_name, recipe, options, upstream)
    report.episodes.append(EpisodeReport(f"dataset:{dataset_name}", [outcome]))
    if outcome.status == "failed":
        raise VedError(f"export failed: {outcome.reason}")
    from ved_data.stages.export import dataset_summary  # local: export pulls in lerobot

    summary = dataset_summary(outcome.path)
    artifact = Path(summary["path"])
    dataset_path = show_current_dataset(ws, summary["repo_id"], artifact)
    if output is not None:
        dataset_path = _publish(artifact, output)
    summary["artifact"] = str(artifact)
    summary["path"] = str(dataset_path)
    return CanonicalizeResult(report, dataset_path, summary)


def show_current_dataset(ws: Workspace, repo_id: str, artifact: Path) -> Path:
    """Point `<workspace>/lerobot/<repo_id>` at the dataset just exported; returns that stable path.

    The export artifact's own path carries its cache key, so it changes with every setting; this
    one does not, and it is laid out like LeRobot's `HF_LEROBOT_HOME/<repo_id>` (a symlink to the
    artifact, or a copy where the filesystem has no symlinks).
    """
    link = Path(os.path.abspath(ws.dataset_link(repo_id)))
    how = show_dataset_at(link, artifact)
    logger.debug("%s -> %s (%s)", link, artifact, how)
    return link


def resolve_dataset(ref: str | Path, workspace: Path) -> Path:
    """A dataset folder from what a user typed: a path, or a repo id (`ORG/NAME`).

    A repo id is looked up as `<workspace>/lerobot/<repo_id>` (what `canonicalize` prints), then in
    LeRobot's own cache (`$HF_LEROBOT_HOME/<repo_id>`, default ~/.cache/huggingface/lerobot).
    """
    path = Path(ref).expanduser()
    if is_dataset_dir(path):
        return path
    looked = [str(path)]
    text = str(ref)
    try:
        parts = repo_id_parts(text)
    except VedError:
        parts = None
    if parts is not None and not path.is_absolute():
        candidates = [Workspace(Path(workspace)).dataset_link(text), lerobot_home().joinpath(*parts)]
        for candidate in candidates:
            if is_dataset_dir(candidate):
                return candidate
        looked += [str(c) for c in candidates]
    raise VedError(f"no LeRobot dataset (meta/info.json) found for {text!r}; looked at {', '.join(dict.fromkeys(looked))}. "
                   "Pass the path or repo id `ved-data canonicalize` printed")


def lerobot_home() -> Path:
    """LeRobot's dataset cache root, computed as lerobot does (without importing it)."""
    if os.environ.get("HF_LEROBOT_HOME"):
        return Path(os.environ["HF_LEROBOT_HOME"]).expanduser()
    hf_home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return Path(hf_home).expanduser() / "lerobot"


#: What marks a dataset folder as written by ved-data (the export stage's provenance file).
PROVENANCE_MARKER = Path("meta") / "ved_data.json"


def check_output(output: Path, force: bool) -> None:
    """Refuse an `--output` that holds something ved-data did not write, before any work is done.

    Absent, an empty folder, or a dataset ved-data exported (its `meta/ved_data.json`) may be
    replaced; anything else is the user's and is refused unless `force` says to replace it.
    """
    check_workspace_path(output.parent)
    if force or not os.path.lexists(output):
        return
    if output.is_dir() and not output.is_symlink():
        if not any(output.iterdir()) or (output / PROVENANCE_MARKER).is_file():
            return
        what = "a folder with files ved-data did not write"
    else:
        what = "a file" if not output.is_symlink() else "a symlink"
    raise VedError(f"{output}: --output is {what}; choose an empty or new folder, or pass --force to replace it")


def _publish(dataset_path: Path, output: Path) -> Path:
    """Copy the cached dataset to `--output` (the cache stays the source of truth).

    Built in a temporary sibling and swapped in whole; temporary siblings of `output` that a
    killed run left behind (and no live process owns) are removed first.
    """
    import shutil

    from ved_data.workspace import atomic_artifact, owned_by_live_run

    output.parent.mkdir(parents=True, exist_ok=True)
    for leftover in output.parent.glob(f"{output.name}{TMP_MARKER}*"):
        if leftover.is_dir() and not leftover.is_symlink() and not owned_by_live_run(leftover.name):
            shutil.rmtree(leftover, ignore_errors=True)
    if os.path.lexists(output) and not output.is_dir():
        output.unlink()  # a file or symlink the caller allowed to be replaced (--force)
    with atomic_artifact(output) as tmp:
        shutil.copytree(dataset_path, tmp, dirs_exist_ok=True)
    return output


@dataclass
class StatusRow:
    episode: str
    stage: str
    state: str  # done | stale | failed | missing
    detail: str
    size_bytes: int


def status(workspace: Path, options: RunOptions | None = None) -> list[StatusRow]:
    """Episodes × stages: done, stale (inputs or parameters changed), failed (reason), missing.

    Expected keys are recomputed from the workspace's recipe and the raw files, as a run would;
    a stage is `done` when an artifact with that key exists, `stale` when only artifacts made
    with other inputs or parameters exist. The canonical stage is judged for `options` (default:
    the options its most recent artifact was made with).
    """
    from ved_data.capture import open_episode
    from ved_data.workspace import folder_size

    ws = Workspace(Path(workspace))
    state = load_state(ws)
    rows: list[StatusRow] = []
    try:
        folders = discover_episodes(state.raw_root)
    except VedError:
        folders = [state.raw_root / name for name in ws.episode_names()]
    for folder in folders:
        name = folder.name
        try:
            episode = open_episode(folder)
            open_error = ""
        except VedError as error:
            episode, open_error = None, str(error)
        if episode is None:
            rows.append(StatusRow(name, "ingest", "failed", open_error, 0))
            continue
        for stage_name, (expected, existing) in expected_keys(ws, state.recipe, episode, options).items():
            root = ws.stage_root(name, stage_name)
            failure = ws.failure_file(name, stage_name)
            stage = stage_by_name(stage_name)
            if expected in existing:
                manifest = read_manifest(root / expected) or {}
                detail = ", ".join(f"{k}={v}" for k, v in sorted(manifest.get("counters", {}).items()))
                rows.append(StatusRow(name, stage.name, "done", detail, folder_size(root / expected)))
            elif failure.is_file() and read_json(failure).get("key") in (expected, "unopenable"):
                rows.append(StatusRow(name, stage.name, "failed", read_json(failure).get("reason", ""), 0))
            elif existing:
                rows.append(StatusRow(name, stage.name, "stale", "inputs or parameters changed since the last run", folder_size(root)))
            else:
                rows.append(StatusRow(name, stage.name, "missing", "", 0))
    listed = {folder.name for folder in folders}
    for name in ws.episode_names():  # recordings that could not be converted have no folder in the raw root
        failure = ws.failure_file(name, "ingest")
        if name not in listed and failure.is_file() and read_json(failure).get("key") == "unconvertible":
            rows.append(StatusRow(name, "ingest", "failed", read_json(failure).get("reason", ""), 0))
    return rows


def expected_keys(
    ws: Workspace, recipe: Recipe, episode: RawEpisode, options: RunOptions | None = None
) -> dict[str, tuple[str, list[str]]]:
    """Per-episode stage → (the cache key a run would use now, the completed keys on disk).

    Computed as a run computes them, down the stage chain from the raw files; `options` picks the
    canonical variant (default: the options of the stage's most recent artifact).
    """
    from ved_data.workspace import completed_keys

    result: dict[str, tuple[str, list[str]]] = {}
    for stage in EPISODE_STAGE_ORDER:
        root = ws.stage_root(episode.name, stage.name)
        existing = completed_keys(root)
        stage_options = options or latest_options(root, existing)
        upstream = {dep: result[dep][0] for dep in stage.depends_on}
        result[stage.name] = (stage.cache_key(recipe, stage_options, upstream, episode), existing)
    return result


def latest_options(stage_root: Path, keys: list[str]) -> RunOptions:
    """The run options of the most recently written artifact under `stage_root` (defaults if none)."""
    manifests = [(root / "manifest.json") for root in (stage_root / k for k in keys)]
    manifests = [m for m in manifests if m.is_file()]
    if not manifests:
        return RunOptions()
    latest = max(manifests, key=lambda m: m.stat().st_mtime_ns)
    stored = read_json(latest).get("options") or {}
    fields = {f for f in RunOptions.__dataclass_fields__}
    return RunOptions(**{k: v for k, v in stored.items() if k in fields})


def downstream_stages(stage: str) -> list[str]:
    from ved_data.stages import downstream_of

    return downstream_of(stage)


def clean(workspace: Path, stage: str, wait: bool = False) -> list[Path]:
    """Remove `stage`'s artifacts (all episodes) and those of every stage that depends on it."""
    from ved_data.stages import STAGE_NAMES

    if stage not in STAGE_NAMES:
        raise VedError(f"unknown stage {stage!r}; stages are {', '.join(STAGE_NAMES)}")
    ws = Workspace(Path(workspace))
    load_state(ws)
    with workspace_lock(ws.root, "clean", wait):
        return _clean_locked(ws, stage)


def _clean_locked(ws: Workspace, stage: str) -> list[Path]:
    import shutil

    removed: list[Path] = []
    for name in downstream_stages(stage):
        if name == "export":
            targets = list(ws.datasets_root.glob("*/export")) if ws.datasets_root.is_dir() else []
            targets += [ws.lerobot_root]  # the stable paths would point at nothing
        else:
            targets = [ws.stage_root(ep, name) for ep in ws.episode_names()]
            targets += [ws.failure_file(ep, name) for ep in ws.episode_names()]
        for target in targets:
            if target.is_dir():  # rmtree unlinks the symlinks inside lerobot/, never their targets
                shutil.rmtree(target)
                removed.append(target)
            elif target.is_file():
                target.unlink()
    return removed

