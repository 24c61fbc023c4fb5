"""The local engine: episodes in this process (`--jobs 1`) or in a process pool (`--jobs N`).

A thin face over `ved_data.pipeline` (which owns the pool), so that commands treat it and the Ray
engine alike.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

from ved_data.pipeline import EpisodeReport, RunReport, StageOutcome, run_episodes, run_stage
from ved_data.recipe import Recipe
from ved_data.stages import stage_by_name
from ved_data.stages.base import RunOptions
from ved_data.workspace import Workspace


@dataclass(frozen=True)
class LocalEngine:
    jobs: int = 1

    @contextmanager
    def session(self, ws: Workspace, raw_root: Path) -> Iterator["LocalEngine"]:
        """Nothing to start or check on one machine."""
        yield self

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
        return run_episodes(ws, episode_folders, stage_names, recipe, options, self.jobs, on_episode_done, on_stage)

    def export(
        self, ws: Workspace, dataset_name: str, recipe: Recipe, options: RunOptions, upstream: dict[str, tuple[Path, str]]
    ) -> StageOutcome:
        """The export stage over every episode in `upstream`, in this process."""
        root = ws.dataset_stage_root(dataset_name, "export")
        return run_stage(stage_by_name("export"), ws, root, recipe, options, upstream, None, None)
