"""Fast reads of ved-data datasets through lerobot's own `LeRobotDataset`, for the lerobot releases we support.

Why: a ved-data frame carries a 16384-point cloud (98,304 floats). lerobot (0.6.1) reads it in a way
that costs far more than the data itself, for two independent reasons:

1. **Delta queries fetch whole rows.** `DatasetReader._query_hf_dataset` reads an action chunk as
   `hf_dataset[key][rows]` / `hf_dataset[rows][key]`. Since `datasets` 4.4 a custom transform disables
   the lazy-column path, so both forms decode *every* column of the 20 queried rows — 20 clouds per
   sample, to return 20 small action vectors (lerobot issues #2895 / #4392). Upstream fixed it in
   lerobot PR #4314 ("answer delta queries through cached single-column views"). `install()`
   backports that fix, and only where the installed `DatasetReader` lacks it (no `_column_view`
   method) and has the 0.6.x method signatures it replaces.
   TODO: drop `_query_hf_dataset` / `_get_query_timestamps` below once our minimum lerobot contains
   PR #4314 (`DatasetReader._column_view` exists).

2. **Rows go through Python objects.** lerobot's `hf_transform_to_torch` is a `datasets` custom
   transform, and `datasets` hands such a transform Python lists: every float of the cloud becomes a
   Python float and then `torch.tensor(list)` walks them again. No column layout lerobot can declare
   avoids this (fixed-size lists, ArrayND and nested lists all take the same path), and upstream
   keeps the transform. So for datasets whose columns are all numeric scalars or fixed-length
   numeric vectors — ved-data exports are — `install()` replaces lerobot's transform with
   `LeRobotTensorFormatter`, a `datasets` formatter that yields the *same* tensors (same values,
   dtypes and shapes, the same list-of-rows structure for batch queries) straight from the Arrow
   buffers. Datasets with images, strings, language columns or variable-length lists keep
   lerobot's transform untouched, and so does any lerobot whose reader no longer sets
   `hf_transform_to_torch`.

Nothing on disk changes: the fixes are a reading path, so lerobot's own tools (delete / split /
merge, push_to_hub, the visualiser) see a plain LeRobot v3 dataset. `lerobot-train` gets the fixes
through its plugin flag, `--dataset.discover_packages_path=ved_data.export.lerobot_plugin`.
DataLoader workers inherit them when forked; a spawned worker re-installs them when it unpickles the
dataset (the formatter's settings carry `_REINSTALL_ON_UNPICKLE`).
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

FORMAT_TYPE = "ved_data_lerobot_torch"
_NUMERIC_DTYPES = {
    "bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
    "float16", "float32", "float64",
}  # uint64 is left out: lerobot's transform cannot hold all its values either
_ORIGINALS: dict[str, Any] = {}


@dataclass(frozen=True)
class ReadingFixes:
    """Which fixes are active in this process, and why the others are not."""

    delta_queries: str  # "backported (lerobot PR #4314)", "upstream", or why it was left alone
    zero_copy_rows: str  # "installed" or why not

    def to_dict(self) -> dict[str, str]:
        return {"delta_queries": self.delta_queries, "zero_copy_rows": self.zero_copy_rows}


_state: ReadingFixes | None = None


def install() -> ReadingFixes:
    """Install both fixes where the installed lerobot / datasets need and allow them (idempotent)."""
    global _state
    if _state is not None:
        return _state
    from lerobot.datasets import dataset_reader

    reader = dataset_reader.DatasetReader
    delta = _delta_query_status(reader)
    if delta.startswith("backported"):
        for name, replacement in (("_query_hf_dataset", _query_hf_dataset), ("_get_query_timestamps", _get_query_timestamps)):
            _ORIGINALS[name] = getattr(reader, name)
            setattr(reader, name, replacement)
    rows = _zero_copy_rows_status(reader)
    if rows == "installed":
        _ORIGINALS["_load_hf_dataset"] = reader._load_hf_dataset
        reader._load_hf_dataset = _load_hf_dataset
    _state = ReadingFixes(delta_queries=delta, zero_copy_rows=rows)
    logger.info("lerobot reading fixes: delta queries %s; zero-copy rows %s", delta, rows)
    return _state


def is_installed() -> bool:
    """Whether `install()` has run in this process (and `uninstall()` not since)."""
    return _state is not None


def uninstall() -> None:
    """Restore lerobot's own reader methods (datasets opened meanwhile keep the format they got)."""
    global _state
    from lerobot.datasets import dataset_reader

    for name, original in _ORIGINALS.items():
        setattr(dataset_reader.DatasetReader, name, original)
    _ORIGINALS.clear()
    _state = None


@contextmanager
def lerobot_reading_fixes() -> Iterator[ReadingFixes]:
    """Within the block, datasets opened read through the fixes; lerobot's own reader is restored after."""
    was_installed = _state is not None
    fixes = install()
    try:
        yield fixes
    finally:
        if not was_installed:
            uninstall()


# --- 1. delta queries through cached single-column views (backport of lerobot PR #4314) ----------


def _delta_query_status(reader: type) -> str:
    if hasattr(reader, "_column_view"):
        return "upstream"
    expected = {"_query_hf_dataset": ["self", "query_indices"], "_get_query_timestamps": ["self", "current_ts", "query_indices"]}
    for name, params in expected.items():
        method = getattr(reader, name, None)
        if method is None or list(inspect.signature(method).parameters) != params:
            return f"left alone (DatasetReader.{name} is not the lerobot 0.6 method this backport replaces)"
    return "backported (lerobot PR #4314)"


def _column_view(reader: Any, key: str) -> Any:
    """A cached `select_columns(key)` view of the reader's `hf_dataset` (zero-copy schema projection).

    Rows read from the view convert only `key`; the view keeps the dataset's format, so values are
    those of a whole-row read. Rebuilt when `hf_dataset` or its format changes.
    """
    source = reader.hf_dataset
    cache = reader.__dict__.get("_ved_column_views")
    if cache is None or cache[0] is not source or cache[1] != source.format:
        cache = (source, source.format, {})
        reader.__dict__["_ved_column_views"] = cache
    views = cache[2]
    if key not in views:
        views[key] = source.select_columns(key)
    return views[key]


def _relative_rows(reader: Any, absolute: list[int]) -> list[int]:
    mapping = reader._absolute_to_relative_idx
    return absolute if mapping is None else [mapping[i] for i in absolute]


def _query_hf_dataset(self: Any, query_indices: dict[str, list[int]]) -> dict:
    """lerobot 0.6's `_query_hf_dataset`, each key read through its single-column view."""
    import torch

    return {
        key: torch.stack(list(_column_view(self, key)[_relative_rows(self, rows)][key]))
        for key, rows in query_indices.items()
        if key not in self._meta.video_keys
    }


def _get_query_timestamps(self: Any, current_ts: float, query_indices: dict[str, list[int]] | None = None) -> dict[str, list[float]]:
    """lerobot 0.6's `_get_query_timestamps`, the timestamps read through a single-column view."""
    import torch

    query_timestamps = {}
    for key in self._meta.video_keys:
        if query_indices is not None and key in query_indices:
            timestamps = _column_view(self, "timestamp")[_relative_rows(self, query_indices[key])]["timestamp"]
            query_timestamps[key] = torch.stack(list(timestamps)).tolist()
        else:
            query_timestamps[key] = [current_ts]
    return query_timestamps


# --- 2. rows without Python objects ------------------------------------------------------------------


def _zero_copy_rows_status(reader: type) -> str:
    if list(inspect.signature(getattr(reader, "_load_hf_dataset", lambda: None)).parameters) != ["self"]:
        return "left alone (DatasetReader._load_hf_dataset is not the lerobot 0.6 method this wraps)"
    try:
        from datasets.formatting import Formatter, _register_formatter  # noqa: F401
        from lerobot.datasets.io_utils import hf_transform_to_torch  # noqa: F401
    except ImportError as exc:
        return f"unavailable ({exc})"
    _register_format()
    return "installed"


def _register_format() -> None:
    from datasets.formatting import _FORMAT_TYPES, _register_formatter

    if _FORMAT_TYPES.get(FORMAT_TYPE) is not LeRobotTensorFormatter:
        _register_formatter(LeRobotTensorFormatter, FORMAT_TYPE)


def _load_hf_dataset(self: Any) -> Any:
    """lerobot's `_load_hf_dataset`, then the zero-copy formatter where it gives the same tensors."""
    hf_dataset = _ORIGINALS["_load_hf_dataset"](self)
    if converts_like_lerobot(hf_dataset):
        hf_dataset.set_format(FORMAT_TYPE, reinstall=_REINSTALL_ON_UNPICKLE)
    return hf_dataset


def converts_like_lerobot(hf_dataset: Any) -> bool:
    """Whether `LeRobotTensorFormatter` gives exactly what lerobot's transform gives on this dataset.

    True when the dataset carries lerobot's `hf_transform_to_torch` and every column is a numeric
    (or bool) scalar or fixed-length vector of one.
    """
    from lerobot.datasets.io_utils import hf_transform_to_torch

    fmt = hf_dataset.format
    if fmt["type"] != "custom" or fmt["format_kwargs"].get("transform") is not hf_transform_to_torch:
        return False
    if fmt["columns"] is not None and list(fmt["columns"]) != list(hf_dataset.column_names):
        return False
    return all(_plain_numeric(feature) for feature in hf_dataset.features.values())


def _plain_numeric(feature: Any) -> bool:
    import datasets

    if isinstance(feature, datasets.Value):
        return feature.dtype in _NUMERIC_DTYPES
    if isinstance(feature, datasets.Sequence):
        return getattr(feature, "length", -1) > 0 and isinstance(feature.feature, datasets.Value) and feature.feature.dtype in _NUMERIC_DTYPES
    return False


def _torch_dtype_of(array: np.ndarray) -> Any:
    """The dtype `torch.tensor` gives the Python values lerobot's transform sees: bool, int64, default float."""
    import torch

    if array.dtype == np.bool_:
        return torch.bool
    if np.issubdtype(array.dtype, np.integer):
        return torch.int64
    return torch.get_default_dtype()


def _column_rows(column: Any) -> list:
    """One tensor per row of a numeric Arrow column (scalars 0-d, fixed-length lists 1-d)."""
    import pyarrow as pa
    import torch
    from lerobot.datasets.io_utils import hf_transform_to_torch

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if array.null_count or len(array) == 0:  # lerobot's own path for what has no dense numeric form
        return hf_transform_to_torch({"column": array.to_pylist()})["column"] if len(array) else []
    if pa.types.is_fixed_size_list(array.type):
        values = array.flatten()
        if values.null_count:
            return hf_transform_to_torch({"column": array.to_pylist()})["column"]
        numbers = values.to_numpy(zero_copy_only=False).reshape(len(array), array.type.list_size)
    else:
        numbers = array.to_numpy(zero_copy_only=False)
    return list(torch.tensor(numbers, dtype=_torch_dtype_of(numbers)).unbind(0))


def _formatter_base() -> type:
    from datasets.formatting import Formatter

    return Formatter


class LeRobotTensorFormatter(_formatter_base()):  # type: ignore[misc]
    """`hf_transform_to_torch`'s output (rows: dict of tensors; batches and columns: lists of row
    tensors), built from the Arrow buffers instead of Python objects. Only set on datasets where
    `converts_like_lerobot` holds."""

    def __init__(self, features: Any = None, token_per_repo_id: Any = None, reinstall: Any = None) -> None:
        super().__init__(features=features, token_per_repo_id=token_per_repo_id)

    def format_batch(self, pa_table: Any) -> dict[str, list]:
        return {name: _column_rows(pa_table[name]) for name in pa_table.column_names}

    def format_row(self, pa_table: Any) -> dict[str, Any]:
        return {name: rows[0] for name, rows in self.format_batch(pa_table).items()}

    def format_column(self, pa_table: Any) -> list:
        return _column_rows(pa_table[pa_table.column_names[0]])


class _ReinstallOnUnpickle:
    """Rides in the dataset's format settings so that a spawned DataLoader worker, unpickling the
    dataset, imports this module and installs the fixes before the formatter is looked up."""

    def __reduce__(self) -> tuple:
        return (_reinstalled, ())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _ReinstallOnUnpickle)

    def __hash__(self) -> int:
        return 0


def _reinstalled() -> _ReinstallOnUnpickle:
    install()
    return _REINSTALL_ON_UNPICKLE


_REINSTALL_ON_UNPICKLE = _ReinstallOnUnpickle()
