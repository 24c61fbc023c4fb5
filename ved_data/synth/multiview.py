"""A genuinely two-camera episode for tests: the same synthetic scene rendered from a second pose.

Why: fusing cameras is only testable on frames where the two views disagree the way real ones
do: surfaces one camera sees and the other does not (occluded, out of its view), the hand seen
from another side. `render_episode(config, T_ref_view=...)` renders the very scene and motion from
another camera pose, so both views (and their ground truth) are exact. The second camera orbits
the point the reference camera looks at on the table, about the vertical, by `orbit_deg`.

The written episode is the project's raw layout with one extra camera (`capture.json`
`cameras`, frames under `cameras/<name>/`), its timestamps shifted by `clock_offset_s` (a
second camera's frames never carry the reference's exact stamps; the pairing must find them).
Ground truth of the second view is in `cameras/<name>/ground_truth/` (`load_masks`,
`load_pixel_truth` read it). Rendering is ~0.5 s a frame at 320x240, so the result is cached
like the static-camera episode's (`static_camera.CACHE_ROOT`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ved_data.synth.episode import SynthEpisodeConfig, render_episode
from ved_data.synth.static_camera import _cache_key, static_camera_config, write_cached_episode
from ved_data.synth.writer import CAPTURE_FILE, DEPTH_SCALE, capture_dict, write_episode

SECOND_CAMERA = "side"
ORBIT_DEG = 40.0
"""Far enough round that each camera sees surfaces the other does not, near enough that most overlap."""
CLOCK_OFFSET_S = 0.013
"""The second camera's stamps lag the reference's by this (well within half a 10 fps frame)."""
TWO_CAMERA_FRAMES = 12


def two_camera_config(n_frames: int = TWO_CAMERA_FRAMES) -> SynthEpisodeConfig:
    """The static-camera episode (arm from the border, small held block), noise-free depth, fewer frames."""
    return static_camera_config(n_frames=n_frames, depth_noise=False)


def orbit_view(T_world_ref: np.ndarray, orbit_deg: float) -> np.ndarray:
    """T_ref_view (4x4): a camera moved round the vertical axis through the table point the
    reference camera looks at (its optical axis meets z = 0) by `orbit_deg`, looking the same way relative to it."""
    T_world_ref = np.asarray(T_world_ref, dtype=np.float64)
    position, axis = T_world_ref[:3, 3], T_world_ref[:3, 2]
    target = position - axis * (position[2] / axis[2])
    angle = np.deg2rad(orbit_deg)
    R = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    T_world_view = np.eye(4)
    T_world_view[:3, :3] = R @ T_world_ref[:3, :3]
    T_world_view[:3, 3] = target + R @ (position - target)
    return np.linalg.inv(T_world_ref) @ T_world_view


def _write(folder: Path, config: SynthEpisodeConfig, orbit_deg: float, clock_offset_s: float, name: str) -> None:
    reference = render_episode(config)
    T_ref_view = orbit_view(reference.T_world_cam, orbit_deg)
    view = render_episode(config, T_ref_view=T_ref_view)
    write_episode(reference, folder, pixel_truth=True)
    camera_folder = folder / "cameras" / name
    write_episode(view, camera_folder, pixel_truth=True)
    view_meta = capture_dict(view)
    (camera_folder / CAPTURE_FILE).unlink()  # its calibration lives in the episode's capture.json
    meta = json.loads((folder / CAPTURE_FILE).read_text())
    meta["camera_name"] = "front"
    meta["cameras"] = [{
        "name": name,
        "camera": view_meta["camera"],
        "depth_scale": DEPTH_SCALE,
        "T_ref_camera": T_ref_view.tolist(),
        "timestamps": [round(float(t) + clock_offset_s, 6) for t in view.timestamps],
    }]
    (folder / CAPTURE_FILE).write_text(json.dumps(meta, indent=2) + "\n")


def write_two_camera_episode(folder: Path, config: SynthEpisodeConfig | None = None, orbit_deg: float = ORBIT_DEG,
                             clock_offset_s: float = CLOCK_OFFSET_S, name: str = SECOND_CAMERA,
                             use_cache: bool = True) -> Path:
    """Write the two-camera episode into `folder` (new); returns `folder`. Cached after the first render."""
    config = config or two_camera_config()
    cache_name = f"two-camera-{_cache_key(config)}-{orbit_deg:g}-{clock_offset_s:g}-{name}" if use_cache else None
    return write_cached_episode(folder, cache_name, lambda target: _write(target, config, orbit_deg, clock_offset_s, name),
                                "two-camera")
