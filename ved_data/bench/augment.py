"""`ved-data bench augment`: per-sample cost of configuration-decorrelation augmentation.

Measures only the transform (`ved_data.augment.bench_augment`), on a dataset given by the user or,
by default, one exported from the bundled example into a temporary workspace.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from ved_data import api
from ved_data.augment import bench_augment
from ved_data.stages.base import RunOptions


def _repo_id(dataset_root: Path) -> str:
    """The repo id ved-data exported the dataset under (any id works for a local root)."""
    provenance = Path(dataset_root) / "meta" / "ved_data.json"
    if provenance.is_file():
        return json.loads(provenance.read_text()).get("counts", {}).get("repo_id") or f"local/{Path(dataset_root).name}"
    return f"local/{Path(dataset_root).name}"


def bench_augment_cli(dataset: Path | None, samples: int, example_raw: Path) -> dict[str, Any]:
    if dataset is not None:
        return bench_augment(dataset, _repo_id(dataset), samples)
    with tempfile.TemporaryDirectory() as tmp:
        workspace = Path(tmp) / "ws"
        api.ingest(example_raw, "pour_balls", workspace)
        result = api.canonicalize(workspace, RunOptions())
        return bench_augment(result.dataset_path, result.summary["repo_id"], samples)
