"""Which artifact of each stage is the current one for an episode.

A stage root can hold several completed artifacts (one per cache key: other parameters, older
code). The current one is the one whose key the next run would compute, so this recomputes the
keys exactly as `ved_data.api.status` does (same recipe from `workspace.json`, same
`Stage.cache_key` chain over the raw episode, same options of the stage's latest artifact).
When no artifact has the expected key (the stage is stale), the most recently written
completed artifact is used instead and marked `current=False`, so a stale workspace can
still be looked at.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ved_data.api import expected_keys, load_state
from ved_data.capture import RawEpisode, open_episode
from ved_data.errors import VedError
from ved_data.stages import STAGES
from ved_data.stages.base import RunOptions
from ved_data.workspace import MANIFEST_FILE, Workspace, completed_keys

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StageArtifact:
    """One stage's artifact folder for an episode; `current` is False when it is stale."""

    stage: str
    path: Path
    key: str
    current: bool


def resolve_episode_name(workspace: Path, episode: str | int | None) -> str:
    """An episode's name from its name or its index in the workspace (None: the first one)."""
    names = Workspace(Path(workspace)).episode_names()
    if not names:
        raise VedError(f"{workspace}: no episodes in this workspace yet; run `ved-data ingest` first")
    if episode is None:
        return names[0]
    text = str(episode)
    if text in names:
        return text
    if text.isdigit() and int(text) < len(names):
        return names[int(text)]
    raise VedError(f"{workspace}: no episode {text!r}; episodes are {', '.join(names)} (or their index 0..{len(names) - 1})")


def _latest_completed(stage_root: Path, keys: list[str]) -> str:
    return max(keys, key=lambda k: (stage_root / k / MANIFEST_FILE).stat().st_mtime_ns)


def resolve_episode_artifacts(workspace: Path, episode: str, options: RunOptions | None = None) -> dict[str, StageArtifact]:
    """The artifact of every per-episode stage that has one, keyed by stage name.

    `options` picks the canonical variant to show (default: the options of the latest canonical
    artifact, as `ved-data status` does).
    """
    ws = Workspace(Path(workspace))
    state = load_state(ws)
    raw: RawEpisode | None
    try:
        raw = open_episode(state.raw_root / episode)
    except VedError as error:
        logger.warning("%s: raw episode unavailable (%s); showing the latest artifact of each stage", episode, error)
        raw = None
    keys = expected_keys(ws, state.recipe, raw, options) if raw is not None else {}
    resolved: dict[str, StageArtifact] = {}
    for stage in (s for s in STAGES if s.per_episode):
        root = ws.stage_root(episode, stage.name)
        expected, existing = keys.get(stage.name, (None, completed_keys(root)))
        if expected is not None and expected in existing:
            resolved[stage.name] = StageArtifact(stage.name, root / expected, expected, True)
        elif existing:
            latest = _latest_completed(root, existing)
            logger.warning("%s/%s: no artifact for the current inputs; showing the latest one (%s)", episode, stage.name, latest)
            resolved[stage.name] = StageArtifact(stage.name, root / latest, latest, False)
    return resolved
