"""Where the files that ship with ved-data (task recipes, JSON schemas) are found.

In a source checkout they sit at the repository root (`pipelines/`, `schemas/`); in an installed
wheel they are packaged under `ved_data/_data/`. Every other module asks here instead of building
the path itself.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
_REPO_ROOT = _PACKAGE_DIR.parent


def _resource_dir(name: str) -> Path:
    for candidate in (_REPO_ROOT / name, _PACKAGE_DIR / "_data" / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"ved-data resource folder {name!r} not found beside {_PACKAGE_DIR}")


def pipelines_dir() -> Path:
    """Folder of the shipped task recipes (`<task>.toml`)."""
    return _resource_dir("pipelines")


def schemas_dir() -> Path:
    """Folder of the shipped JSON schemas (data contracts)."""
    return _resource_dir("schemas")
