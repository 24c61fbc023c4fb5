"""Helpers of `ved-data bench pipeline` (the benchmark itself prints figures; it is not timed here)."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import write_raw_episode
from ved_data.bench.pipeline import episode_cache_name, repeated_episode, stage_seconds
from ved_data.capture import discover_episodes, open_episode, validate_frames


def test_cache_name_names_every_parameter() -> None:
    names = {episode_cache_name(w, h, n, fps, seed) for w, h, n, fps, seed in
             [(640, 480, 300, 30, 0), (1280, 720, 300, 30, 0), (640, 480, 30, 30, 0), (640, 480, 300, 10, 0), (640, 480, 300, 30, 1)]}
    assert len(names) == 5


def test_repeated_episode_is_a_valid_longer_episode_of_hard_links(tmp_path: Path) -> None:
    write_raw_episode(tmp_path / "raw" / "synth_000", n_frames=3)
    root = repeated_episode(tmp_path / "raw", 4, tmp_path / "long")
    episode = open_episode(discover_episodes(root)[0])
    validate_frames(episode)
    assert episode.num_frames == 12
    assert episode.color_paths[7].stat().st_ino == (tmp_path / "raw" / "synth_000" / "color" / "000001.png").stat().st_ino
    assert (episode.read_color(7) == episode.read_color(1)).all()


def test_stage_seconds_sums_the_manifests(tmp_path: Path) -> None:
    for episode, seconds in (("a", 1.5), ("b", 2.0)):
        folder = tmp_path / "episodes" / episode / "hands" / "key"
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({"stage": "hands", "seconds": seconds}))
    assert stage_seconds(tmp_path) == {"hands": 3.5}
