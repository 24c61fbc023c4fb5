"""The JSON schemas in `schemas/` are generated from the pydantic models that validate in code.

One source of truth: the models check data at run time; `write_schemas` renders them for people
and other tools; a test fails when the committed files drift from the models.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from ved_data.capture import capture_json_schema
from ved_data.recipe import recipe_json_schema

GENERATED_SCHEMAS: dict[str, Callable[[], dict]] = {
    "capture.schema.json": capture_json_schema,
    "recipe.schema.json": recipe_json_schema,
}


def render_schema(name: str) -> str:
    return json.dumps(GENERATED_SCHEMAS[name](), indent=2, sort_keys=True) + "\n"


def write_schemas(folder: Path) -> list[Path]:
    """(Re)write every generated schema into `folder`; returns the paths written."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in GENERATED_SCHEMAS:
        path = folder / name
        path.write_text(render_schema(name))
        written.append(path)
    return written


if __name__ == "__main__":
    from ved_data.resources import schemas_dir

    for path in write_schemas(schemas_dir()):
        print(path)
