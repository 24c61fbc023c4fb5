"""What the export records of the cameras fused into each episode's canonical clouds."""

from __future__ import annotations

from typing import Any

from ved_data.capture import CaptureMeta

#: The reference camera's name when capture.json gives none (`camera_name`).
UNNAMED_REFERENCE = "reference"


def cameras_provenance(metas: dict[str, CaptureMeta]) -> dict[str, Any]:
    """`meta/ved_data.json` `cameras`: per episode the reference camera (the frame of clouds, actions
    and CER), the extra cameras fused into its clouds and their extrinsics (`T_ref_camera`)."""
    episodes = {}
    for episode, meta in sorted(metas.items()):
        extra = meta.cameras or []
        episodes[episode] = {
            "reference_camera": meta.camera_name or UNNAMED_REFERENCE,
            "fused_cameras": [meta.camera_name or UNNAMED_REFERENCE, *(c.name for c in extra)],
            "T_ref_camera": {c.name: c.T_ref_camera for c in extra},
            "intrinsics": {c.name: c.camera.model_dump(mode="json") for c in extra},
        }
    references = sorted({e["reference_camera"] for e in episodes.values()})
    return {
        "frame": "every episode's point clouds, actions and CER are in its reference camera's frame",
        "reference_camera": references[0] if len(references) == 1 else references,
        "episodes": episodes,
    }
