"""Where the stages run: this machine (`LocalEngine`: in-process or a process pool, `--jobs`) or a
Ray cluster (`RayEngine`, `--engine ray`). Stages never know which engine runs them.

An engine does two things for a command, inside its `session` (the command's lifetime: a Ray
cluster is connected or started once, and the workspace checked from every node):

- `run_episodes`: the per-episode stage chains, one unit of work per episode, with the runner's
  own cache keys and atomic artifact writes (`ved_data.pipeline.run_episode`), so a re-run on
  either engine skips what the other finished;
- `export`: the dataset-level export, as one stage (local) or as shards merged with lerobot's own
  `aggregate_datasets` (Ray; `ved_data.engines.sharded_export`).
"""

from __future__ import annotations

from ved_data.engines.local import LocalEngine
from ved_data.engines.ray_cluster import RayEngine

Engine = LocalEngine | RayEngine

__all__ = ["Engine", "LocalEngine", "RayEngine"]
