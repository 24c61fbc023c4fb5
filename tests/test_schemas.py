"""Committed JSON schemas match the models that validate in code; shipped recipes validate."""

from __future__ import annotations

import json

import pytest

from ved_data.errors import RecipeError
from ved_data.recipe import available_tasks, load_recipe, recipe_from_dict
from ved_data.resources import schemas_dir
from ved_data.schemas import GENERATED_SCHEMAS, render_schema


@pytest.mark.parametrize("name", sorted(GENERATED_SCHEMAS))
def test_committed_schema_is_current(name: str) -> None:
    committed = (schemas_dir() / name).read_text()
    assert committed == render_schema(name), f"schemas/{name} is stale: run python -m ved_data.schemas"


def test_the_papers_five_tasks_ship_and_validate() -> None:
    assert set(available_tasks()) >= {"collect_block", "close_box", "open_drawer", "pour_balls", "rotate_plate"}
    for task in available_tasks():
        recipe = load_recipe(task)
        assert recipe.task.name == task and recipe.task.description
        assert recipe.cloud.voxel_size == pytest.approx(0.005)
        assert recipe.workspace.min == (-0.5, -0.6, 0.3) and recipe.workspace.max == (0.5, 0.4, 1.3)


def test_recipe_errors_name_every_problem() -> None:
    with pytest.raises(RecipeError) as info:
        recipe_from_dict({"task": {"name": "x"}, "cloud": {"voxel_size": -1}, "bogus": {}}, source="bad.toml")
    message = str(info.value)
    assert "bad.toml" in message and "task.description" in message and "cloud.voxel_size" in message and "bogus" in message


def test_unknown_task_lists_the_shipped_ones() -> None:
    with pytest.raises(RecipeError, match="pour_balls"):
        load_recipe("no_such_task")


def test_recipe_digest_changes_with_a_setting() -> None:
    base = load_recipe("pour_balls")
    changed = recipe_from_dict({**json.loads(base.model_dump_json()), "cloud": {"voxel_size": 0.01}})
    assert base.digest() != changed.digest()


def test_a_bad_stage_setting_fails_before_any_work_naming_the_stage() -> None:
    from ved_data.stages import check_recipe

    base = json.loads(load_recipe("pour_balls").model_dump_json())
    check_recipe(recipe_from_dict(base))
    cases = [  # (recipe section, bad value, stage that reads the section)
        ("filter", {"max_gap_frames": -1}, "actions"),
        ("masks", {"dilation_px": 10, "no_such": 1}, "masks"),
        ("hands", {"hand_selection": "both"}, "hands"),
    ]
    for section, bad, stage in cases:
        with pytest.raises(RecipeError, match=f"stage '{stage}'"):
            check_recipe(recipe_from_dict({**base, section: bad}))
