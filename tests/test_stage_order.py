"""The runner's stage order comes from each stage's `depends_on`, not from the order of a tuple."""

from __future__ import annotations

import pytest

from ved_data.pipeline import EPISODE_STAGE_ORDER, execution_order
from ved_data.stages import STAGES
from ved_data.stages.base import Stage


def _stage(name: str, depends_on: tuple[str, ...] = ()) -> Stage:
    cls = type(f"{name.title()}Stage", (Stage,), {"name": name, "depends_on": depends_on, "run": lambda self, ctx: None})
    return cls()


def _respects_dependencies(order: tuple[Stage, ...]) -> bool:
    position = {stage.name: i for i, stage in enumerate(order)}
    return all(position[dep] < position[stage.name] for stage in order for dep in stage.depends_on)


def test_every_stage_runs_after_what_it_reads():
    assert _respects_dependencies(EPISODE_STAGE_ORDER)
    assert [s.name for s in EPISODE_STAGE_ORDER] == [s.name for s in STAGES if s.per_episode]


def test_a_stage_declared_before_what_it_reads_still_runs_after_it():
    reversed_declaration = tuple(reversed(EPISODE_STAGE_ORDER))  # canonical first, ingest last
    order = execution_order(reversed_declaration)
    assert _respects_dependencies(order)
    assert order[0].name == "ingest" and order[-1].name == "canonical"


def test_independent_stages_keep_their_declaration_order():
    a, b, c = _stage("a"), _stage("b", ("a",)), _stage("c", ("a",))
    assert [s.name for s in execution_order((c, b, a))] == ["a", "c", "b"]


def test_an_unknown_dependency_or_a_cycle_is_named():
    with pytest.raises(ValueError, match="'b' depends on unknown stage"):
        execution_order((_stage("a"), _stage("b", ("nowhere",))))
    with pytest.raises(ValueError, match="cycle"):
        execution_order((_stage("a", ("b",)), _stage("b", ("a",))))
