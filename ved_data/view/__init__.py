"""Look at what the pipeline made, in rerun: a workspace episode's stages, or an exported dataset.

    from ved_data.view import view_episode, view_dataset
    view_episode("ved-work", "episode_000", save="episode_000.rrd")   # then: rerun episode_000.rrd
    view_dataset(dataset_path, episode_index=0)                        # spawns a viewer if a display exists

Modules: `entities` (paths and colours), `resolve` (the current artifact per stage),
`workspace_view` / `dataset_view` (what is logged), `blueprint` (layout), `recording` (sinks).
"""

from ved_data.view.commands import ViewResult, view_dataset, view_episode
from ved_data.view.resolve import StageArtifact, resolve_episode_artifacts, resolve_episode_name

__all__ = ["ViewResult", "view_episode", "view_dataset", "StageArtifact", "resolve_episode_artifacts", "resolve_episode_name"]
