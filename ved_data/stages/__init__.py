"""The stages of the pipeline, in execution order.

ingest → hands → masks → frames → actions → canonical are per episode; export is per dataset.
"""

from __future__ import annotations

from ved_data.stages.actions import ActionsStage
from ved_data.stages.base import RunOptions, Stage, StageContext
from ved_data.stages.canonical import CanonicalStage
from ved_data.stages.export import ExportStage
from ved_data.stages.frames import FramesStage
from ved_data.stages.hands import HandsStage
from ved_data.stages.ingest import IngestStage
from ved_data.stages.masks import MasksStage

STAGES: tuple[Stage, ...] = (
    IngestStage(),
    HandsStage(),
    MasksStage(),
    FramesStage(),
    ActionsStage(),
    CanonicalStage(),
    ExportStage(),
)
STAGE_NAMES = tuple(stage.name for stage in STAGES)


def stage_by_name(name: str) -> Stage:
    for stage in STAGES:
        if stage.name == name:
            return stage
    raise KeyError(f"unknown stage {name!r}; stages are {', '.join(STAGE_NAMES)}")


def check_recipe(recipe) -> None:
    """Build every stage's configuration from the recipe now, so a bad setting fails before any work
    starts, with the section named (the recipe schema leaves stage sections to the stages' own models)."""
    from ved_data.errors import RecipeError

    options = RunOptions()
    for stage in STAGES:
        try:
            stage.params(recipe, options)
        except Exception as error:  # pydantic ValidationError, TypeError (unknown field), VedError
            raise RecipeError(f"recipe {recipe.task.name!r}: settings of stage {stage.name!r} are invalid: {error}") from error


def downstream_of(name: str) -> list[str]:
    """`name` and every stage that (transitively) reads its artifact, in execution order."""
    affected = {name}
    for stage in STAGES:
        if affected & set(stage.depends_on):
            affected.add(stage.name)
    if "canonical" in affected:
        affected.add("export")
    return [s.name for s in STAGES if s.name in affected]


__all__ = ["STAGES", "STAGE_NAMES", "RunOptions", "Stage", "StageContext", "check_recipe", "downstream_of", "stage_by_name"]
