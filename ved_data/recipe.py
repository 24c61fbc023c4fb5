"""Task recipes: the declarative, per-task settings every stage reads (`pipelines/<task>.toml`).

A recipe is data, not code: it names the task string that goes into the dataset, the workspace
crop, the voxel size, the gripper model and the settings of every stage. The paper's reference
values are the defaults here, named once, so that a recipe only says what differs.
Sections owned by a stage's own config class (hands, lifting, masks, frames, width_map, filter,
phases, robot) are validated by that class when the stage builds it.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ved_data.cer import DAHUAN_AG95_MAX_WIDTH_M, PAPER_BAR_THICKNESS_M, PAPER_FINGER_SIZE_M
from ved_data.errors import RecipeError
from ved_data.geometry.voxel import PAPER_VOXEL_SIZE_M, PAPER_WORKSPACE_MAX_M, PAPER_WORKSPACE_MIN_M
from ved_data.resources import pipelines_dir

# The method paper's reference values (appendix "Implementation Details") are named once, where
# the code that uses them lives (ved_data.cer, ved_data.geometry.voxel); the recipe takes them as
# its defaults.
PAPER_MASK_DILATION_PX = 10
PAPER_ACTION_CHUNK = 20
DEFAULT_NUM_POINTS = 16384


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TaskSection(_Section):
    name: str = Field(description="short task id, e.g. pour_balls")
    description: str = Field(description="the natural-language task string stored with every frame")


class WorkspaceSection(_Section):
    """Axis-aligned crop in the camera frame, metres."""

    min: tuple[float, float, float] = PAPER_WORKSPACE_MIN_M
    max: tuple[float, float, float] = PAPER_WORKSPACE_MAX_M

    @model_validator(mode="after")
    def _ordered(self) -> "WorkspaceSection":
        if any(lo >= hi for lo, hi in zip(self.min, self.max)):
            raise ValueError(f"workspace min {self.min} must be below max {self.max} on every axis")
        return self


class CloudSection(_Section):
    voxel_size: float = Field(default=PAPER_VOXEL_SIZE_M, gt=0, description="voxel edge, metres")


class GripperSection(_Section):
    """The gripper the CER stands for; its sizes shape the CER and clamp the width."""

    model: str = "dahuan_ag95"
    max_width: float = Field(default=DAHUAN_AG95_MAX_WIDTH_M, gt=0)
    finger_size: tuple[float, float, float] = Field(
        default=PAPER_FINGER_SIZE_M, description="finger box along opening x, lateral y, approach z (m)"
    )
    bar_thickness: float = Field(default=PAPER_BAR_THICKNESS_M, gt=0, description="proximal bar thickness along z (m)")


class CerSection(_Section):
    design: str = Field(default="gripper", description="gripper | tips | pose | position")


class ExportSection(_Section):
    num_points: int = Field(default=DEFAULT_NUM_POINTS, gt=0, description="fixed cloud size N per frame")
    action_chunk: int = Field(default=PAPER_ACTION_CHUNK, gt=0, description="action chunk the docs suggest")
    camera_key: str = Field(default="cam", description="name of the camera in observation.images.<key>")


class Recipe(BaseModel):
    """One task's settings. Stage sections not listed as typed fields are dicts of that stage's config."""

    model_config = ConfigDict(extra="forbid")
    task: TaskSection
    workspace: WorkspaceSection = WorkspaceSection()
    cloud: CloudSection = CloudSection()
    gripper: GripperSection = GripperSection()
    cer: CerSection = CerSection()
    export: ExportSection = ExportSection()
    hands: dict[str, Any] = Field(default_factory=dict)
    lifting: dict[str, Any] = Field(default_factory=dict)
    masks: dict[str, Any] = Field(default_factory=lambda: {"dilation_px": PAPER_MASK_DILATION_PX})
    frames: dict[str, Any] = Field(default_factory=dict)
    width_map: dict[str, Any] = Field(default_factory=dict)
    filter: dict[str, Any] = Field(default_factory=dict)
    phases: dict[str, Any] = Field(default_factory=dict)
    robot: dict[str, Any] = Field(default_factory=dict, description="robot, gripper model and camera extrinsics (ved_data.robot.config)")

    def digest(self) -> str:
        """Stable short hash of every setting, recorded as provenance in the dataset."""
        canonical = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def available_tasks() -> list[str]:
    """Names of the recipes shipped in `pipelines/`."""
    return sorted(path.stem for path in pipelines_dir().glob("*.toml"))


def load_recipe(task_or_path: str | Path) -> Recipe:
    """Load a recipe by task name (a shipped `pipelines/<task>.toml`) or by file path."""
    candidate = Path(task_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        path = candidate
    else:
        path = pipelines_dir() / f"{task_or_path}.toml"
        if not path.is_file():
            raise RecipeError(
                f"no recipe named {task_or_path!r}; shipped tasks: {', '.join(available_tasks())} "
                f"(or pass a path to a .toml file)"
            )
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise RecipeError(f"{path}: cannot read recipe ({error})") from error
    return recipe_from_dict(data, source=str(path))


def recipe_from_dict(data: dict[str, Any], source: str = "<recipe>") -> Recipe:
    """Validate a recipe given as a dict, collecting every problem into one message."""
    try:
        return Recipe.model_validate(data)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in issue['loc'])}: {issue['msg']}" for issue in error.errors()
        )
        raise RecipeError(f"{source}: invalid recipe: {problems}") from error


def recipe_json_schema() -> dict:
    """The JSON schema of a recipe file, generated from the model (kept in `schemas/`)."""
    schema = Recipe.model_json_schema()
    schema["$id"] = "https://github.com/ved-data/ved-data/schemas/recipe.schema.json"
    schema["title"] = "ved-data task recipe (pipelines/<task>.toml)"
    return schema
