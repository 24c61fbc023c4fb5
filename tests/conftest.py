"""Shared fixtures: the real test material in tests/data/ and small raw-capture factories."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Real captures the tests read, kept in the repository with their SOURCE.txt and licence
#: (tests/data/README.md), so that a clone anywhere passes its tests.
TEST_DATA = REPO_ROOT / "tests" / "data"
EXAMPLE_RAW = REPO_ROOT / "examples" / "raw"


def write_raw_episode(
    folder: Path,
    n_frames: int = 3,
    width: int = 64,
    height: int = 48,
    fps: float = 10.0,
    seed: int = 0,
    timestamps: list[float] | None = None,
    **meta_overrides,
) -> Path:
    """A small, valid raw episode (random texture over a plane at ~0.6 m), no hand in it."""
    rng = np.random.default_rng(seed)
    (folder / "color").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    for i in range(n_frames):
        color = rng.integers(0, 255, size=(height, width, 3), dtype=np.uint8)
        depth = (600 + rng.integers(0, 5, size=(height, width))).astype(np.uint16)
        cv2.imwrite(str(folder / "color" / f"{i:06d}.png"), color)
        cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), depth)
    meta = {
        "schema_version": 1,
        "camera": {"width": width, "height": height, "fx": 60.0, "fy": 60.0, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5},
        "depth_scale": 0.001,
        "depth_registered_to_color": True,
        "fps": fps,
        "timestamps": timestamps if timestamps is not None else [i / fps for i in range(n_frames)],
    }
    for key, value in meta_overrides.items():
        meta[key] = value
    (folder / "capture.json").write_text(json.dumps(meta))
    return folder


def tree_fingerprint(root: Path) -> dict[str, tuple[int, int, str]]:
    """(size, mtime_ns, sha256) of every file under root: proves raw data is never written."""
    out = {}
    for path in sorted(root.rglob("*")):
        if path.is_file():
            stat = path.stat()
            out[str(path.relative_to(root))] = (stat.st_size, stat.st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest())
    return out


@pytest.fixture(scope="session")
def example_build(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The bundled example run through the whole pipeline once per test session (real components)."""
    from ved_data import api
    from ved_data.stages.base import RunOptions

    workspace = tmp_path_factory.mktemp("example-ws")
    raw_before = tree_fingerprint(EXAMPLE_RAW)
    ingest_report = api.ingest(EXAMPLE_RAW, "pour_balls", workspace)
    result = api.canonicalize(workspace, RunOptions(cer_design="gripper"))
    return {"workspace": workspace, "ingest": ingest_report, "result": result, "raw_before": raw_before}


ONE_EPISODE = EXAMPLE_RAW / "episode_001"  # has all five phases
ONE_EPISODE_NUM_POINTS = 4096


@pytest.fixture(scope="session")
def one_episode_dataset(request: pytest.FixtureRequest) -> tuple[Path, str]:
    """One bundled example episode through the real pipeline, exported with 4096-point clouds.

    Built under pytest's cache folder, so later sessions find every stage cached by the pipeline's
    own keys. Returns (dataset root, repo id).
    """
    import shutil

    from ved_data import api
    from ved_data.stages.base import RunOptions

    cache = Path(request.config.cache.mkdir("ved_data_one_episode"))
    raw = cache / "raw"
    if not (raw / ONE_EPISODE.name / "capture.json").is_file():
        shutil.rmtree(raw, ignore_errors=True)
        shutil.copytree(ONE_EPISODE, cache / "raw.partial" / ONE_EPISODE.name, dirs_exist_ok=True)
        (cache / "raw.partial").rename(raw)
    api.ingest(raw, "pour_balls", cache / "ws")
    result = api.canonicalize(cache / "ws", RunOptions(), [f"export.num_points={ONE_EPISODE_NUM_POINTS}"])
    return result.dataset_path, result.summary["repo_id"]
