"""Helpers of `ved-data bench pipeline` (the benchmark itself prints figures; it is not timed here)."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import write_raw_episode
from ved_data.bench.pipeline import episode_cache_name, looped_episode, memory_growth, repeated_episode, stage_seconds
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


def test_looped_episode_plays_forward_and_back_without_a_jump(tmp_path: Path) -> None:
    write_raw_episode(tmp_path / "raw" / "synth_000", n_frames=4)
    root = looped_episode(tmp_path / "raw", 11, tmp_path / "long")
    episode = open_episode(discover_episodes(root)[0])
    validate_frames(episode)
    assert episode.num_frames == 11
    source = tmp_path / "raw" / "synth_000" / "color"
    played = [next(i for i in range(4) if path.stat().st_ino == (source / f"{i:06d}.png").stat().st_ino)
              for path in episode.color_paths]
    assert played == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2]
    assert episode.timestamps[-1] == 10 / episode.meta.fps


def test_stage_seconds_sums_the_manifests(tmp_path: Path) -> None:
    for episode, seconds in (("a", 1.5), ("b", 2.0)):
        folder = tmp_path / "episodes" / episode / "hands" / "key"
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({"stage": "hands", "seconds": seconds}))
    assert stage_seconds(tmp_path) == {"hands": 3.5}


def test_memory_growth_is_the_slope_between_the_shortest_and_longest_runs() -> None:
    figures = {"640x480_x1_frames": 30, "640x480_x4_frames": 120, "640x480_x2_frames": 60,
               "640x480_x1_peak_rss_ingest_mb": 300.0, "640x480_x4_peak_rss_ingest_mb": 300.0, "640x480_x2_peak_rss_ingest_mb": 900.0,
               "640x480_x1_peak_rss_canonicalize_mb": 1000.0, "640x480_x4_peak_rss_canonicalize_mb": 1090.0,
               "640x480_x2_peak_rss_canonicalize_mb": 1.0}
    growth = memory_growth(figures, "640x480", [1, 2, 4])
    assert growth["640x480_ingest_rss_growth_mb_per_1000_frames"] == 0.0
    assert growth["640x480_canonicalize_rss_growth_mb_per_1000_frames"] == 1000.0
    assert growth["640x480_canonicalize_rss_extrapolated_mb_at_18000_frames"] == 1090.0 + 17_880
    assert memory_growth(figures, "640x480", [4]) == {}
