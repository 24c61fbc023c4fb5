"""What a stage is: a named, versioned function of its declared inputs and parameters.

A stage never decides for itself whether to run. The runner (`ved_data.pipeline`) hashes the
stage's name, version, parameters and the keys of the artifacts it reads into a cache key; the
stage runs only when no completed artifact with that key exists. Bump `version` whenever a
change to a stage's code changes its output, so old caches are not trusted: a committed fingerprint
of each stage's code (`ved_data.stages.fingerprint`, docs/caching.md) makes a test fail until the
change is recorded with a bump or as "output unchanged".
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from ved_data.capture import RawEpisode
from ved_data.recipe import Recipe


@dataclass(frozen=True)
class RunOptions:
    """Choices made on the command line rather than in the recipe (they key the cache too)."""

    cer_design: str | None = None
    variant: str = "mask+cer"
    state: str = "cer"
    with_depth: bool = False
    keep_original_views: bool = False
    with_background: bool = False  # also the CER-free canonical view (on-the-fly augmentation re-draws the RGB view on it)
    dataset_name: str | None = None
    output: Path | None = None
    repo_id: str | None = None


@dataclass
class StageContext:
    """Everything a stage's `run` may touch: inputs are read-only, `output` is its own folder."""

    recipe: Recipe
    options: RunOptions
    output: Path
    inputs: dict[str, Path]
    episode: RawEpisode | None = None
    counters: Counter = field(default_factory=Counter)

    def count(self, name: str, amount: int = 1) -> None:
        """Add to a named counter (e.g. `dropped_no_hand`); counters land in the manifest and in status."""
        self.counters[name] += int(amount)


class Stage(ABC):
    """Base of every stage. Subclasses set `name`, `version`, `depends_on` and implement `run`."""

    name: ClassVar[str]
    version: ClassVar[int] = 1
    depends_on: ClassVar[tuple[str, ...]] = ()
    per_episode: ClassVar[bool] = True

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        """The settings that shape this stage's output (JSON-serialisable); part of the cache key."""
        return {}

    def input_fingerprint(self, episode: RawEpisode | None) -> Any:
        """A cheap fingerprint of external inputs (raw files); only stages that read raw data need it."""
        return None

    @abstractmethod
    def run(self, ctx: StageContext) -> None:
        """Compute the artifact into `ctx.output`, counting what happened in `ctx.counters`."""

    def cache_key(self, recipe: Recipe, options: RunOptions, upstream_keys: dict[str, str], episode: RawEpisode | None) -> str:
        payload = {
            "stage": self.name,
            "version": self.version,
            "params": self.params(recipe, options),
            "upstream": upstream_keys,
            "inputs": self.input_fingerprint(episode),
        }
        canonical = json.dumps(payload, sort_keys=True, default=str)
        return hashlib.sha256(canonical.encode()).hexdigest()[:20]
