"""The RISE / RH20T layout, as RISE's `dataset/realworld.py` reads it.

```
<task>/calib/<calib timestamp>/intrinsics.npy   # {serial: 3x3 or 3x4 K}, a pickled dict
<task>/calib/<calib timestamp>/extrinsics.npy   # {serial: 4x4 marker -> camera}; fusing cameras uses it
<task>/train/<episode>/timestamp.txt            # which calib timestamp this episode uses
<task>/train/<episode>/metadata.json            # optional; frames after `finish_time` are cut, as RISE does
<task>/train/<episode>/cam_<serial>/color/<ms>.png
<task>/train/<episode>/cam_<serial>/depth/<ms>.png   # uint16, registered to colour
```

Quirks: frame files are named by their capture time in milliseconds (the timestamps);
depth is millimetres, except for serials starting with `f` (RealSense L515), whose depth is
in quarter millimetres (RISE's `scale = 4000`). RISE reads no distortion (the images are the
RealSense's rectified streams). The calibration files are pickled NumPy dicts and are loaded
with `allow_pickle=True` as RISE loads them: read only recordings you trust. An episode with
several cameras becomes one episode per camera (`<episode>_cam_<serial>`), or, with
`CameraSelection(fuse=True)` (`--fuse-cameras`, `--reference-camera SERIAL`), one multi-camera
episode (`RiseMultiCameraReader`): the reference camera (default: the first serial in sorted
order) is the episode's camera, the others its extra cameras, with `T_ref_camera = E_ref @
inv(E_cam)` from `extrinsics.npy`. RISE's own projector reads `extrinsics[serial]` as the map from
the calibration marker's frame into the camera's ("cam_to_markers", in its inverted naming),
which is what that formula assumes. All cameras' timestamps count from the reference camera's
first frame. An episode whose cameras differ from those of most episodes beside it fails alone.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from ved_data.capture import CameraModel, read_color, read_depth_raw
from ved_data.errors import CaptureError
from ved_data.readers.base import ExtraStream, Frame, StreamCalibration, require

FORMAT = "rise"
CAMERA_PREFIX = "cam_"
SPLITS = ("train", "val", "all")
L515_DEPTH_SCALE_M, DEPTH_SCALE_M = 0.00025, 0.001


def _cameras(episode: Path) -> list[Path]:
    return sorted(p for p in episode.iterdir() if p.is_dir() and p.name.startswith(CAMERA_PREFIX) and (p / "color").is_dir())


def _is_episode(path: Path) -> bool:
    return path.is_dir() and (path / "timestamp.txt").is_file() and bool(_cameras(path))


def _episodes(path: Path) -> list[Path]:
    path = Path(path)
    if _is_episode(path):
        return [path]
    found = [e for split in SPLITS if (path / split).is_dir() for e in sorted((path / split).iterdir()) if _is_episode(e)]
    return found or ([e for e in sorted(path.iterdir()) if _is_episode(e)] if path.is_dir() else [])


def detect(path: Path) -> bool:
    return bool(_episodes(Path(path)))


def sources(path: Path) -> list[Path]:
    """One source per (episode, camera): `<episode>/cam_<serial>`."""
    return [camera for episode in _episodes(Path(path)) for camera in _cameras(episode)]


def episode_name(source: Path) -> str:
    """`<episode>` for a one-camera episode, `<episode>_cam_<serial>` for each camera of a multi-camera one."""
    episode = Path(source).parent
    return f"{episode.name}_{Path(source).name}" if len(_cameras(episode)) > 1 else episode.name


def _calib_root(episode: Path) -> Path:
    for candidate in (episode.parent.parent / "calib", episode.parent / "calib"):
        if candidate.is_dir():
            return candidate
    raise CaptureError("missing calibration: no calib/ folder beside the episodes", path=episode)


def _frame_files(folder: Path) -> dict[int, Path]:
    return {int(p.stem): p for p in folder.iterdir() if p.suffix.lower() == ".png" and p.stem.isdigit()} if folder.is_dir() else {}


def _check_same_cameras_as_siblings(episode: Path) -> None:
    """An episode must have the cameras most episodes of its split have (a policy expects fixed views)."""
    sets = Counter(tuple(c.name for c in _cameras(e)) for e in episode.parent.iterdir() if _is_episode(e))
    mine = tuple(c.name for c in _cameras(episode))
    usual, _ = sets.most_common(1)[0]
    require(mine == usual, f"mismatched cameras: this episode has {len(mine)} camera(s) ({', '.join(mine)}) but most "
            f"episodes beside it have {len(usual)} ({', '.join(usual)})", episode)


class RiseReader:
    def __init__(self, source: Path):
        self.source = Path(source)  # <episode>/cam_<serial>
        episode = self.source.parent
        self.serial = self.source.name.removeprefix(CAMERA_PREFIX)
        self.name = episode_name(self.source)
        _check_same_cameras_as_siblings(episode)
        stamp = (episode / "timestamp.txt").read_text().strip()
        calib = _calib_root(episode) / stamp
        intrinsics_file = calib / "intrinsics.npy"
        require(intrinsics_file.is_file(), f"missing calibration: {intrinsics_file} does not exist "
                f"(timestamp.txt names calib {stamp!r})", episode)
        try:
            table = np.load(intrinsics_file, allow_pickle=True).item()
        except (OSError, ValueError) as error:
            raise CaptureError(f"calibration cannot be read ({error})", path=intrinsics_file) from None
        require(self.serial in table, f"missing calibration: no intrinsics for camera {self.serial} "
                f"(it has {sorted(table)})", intrinsics_file)
        self.K = np.asarray(table[self.serial], dtype=np.float64)[:3, :3]
        extrinsics_file = calib / "extrinsics.npy"
        self.extrinsics = None
        if extrinsics_file.is_file():
            value = np.load(extrinsics_file, allow_pickle=True).item().get(self.serial)
            self.extrinsics = None if value is None else np.asarray(value, dtype=np.float64).reshape(4, 4).tolist()
        colors, depths = _frame_files(self.source / "color"), _frame_files(self.source / "depth")
        finish = None
        if (episode / "metadata.json").is_file():
            finish = json.loads((episode / "metadata.json").read_text()).get("finish_time")
        self.stamps = sorted(t for t in colors if finish is None or t <= finish)
        require(bool(self.stamps), "no colour frames", self.source / "color")
        for stamp_ms in self.stamps:
            require(stamp_ms in depths, f"depth frame {stamp_ms}.png is missing (colour has it)", self.source / "depth")
        self.colors, self.depths = colors, depths
        first = read_color(colors[self.stamps[0]], 0)
        self.size = first.shape[1], first.shape[0]

    def calibration(self) -> StreamCalibration:
        K = self.K
        camera = CameraModel(width=self.size[0], height=self.size[1], fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])
        seconds = (self.stamps[-1] - self.stamps[0]) / 1000.0
        fps = round((len(self.stamps) - 1) / seconds, 3) if seconds > 0 else 30.0
        scale = L515_DEPTH_SCALE_M if self.serial.startswith("f") else DEPTH_SCALE_M
        extra = {"source_format": FORMAT, "camera_serial": self.serial}
        if self.extrinsics is not None:
            extra["rise_calib_extrinsics"] = self.extrinsics
        return StreamCalibration(camera, scale, fps, extra)

    def frames(self, origin_ms: int | None = None) -> Iterator[Frame]:
        """Frames in time order; timestamps count from `origin_ms` (default: this camera's first frame)."""
        first = self.stamps[0] if origin_ms is None else origin_ms
        for index, stamp_ms in enumerate(self.stamps):
            yield Frame(timestamp=(stamp_ms - first) / 1000.0, depth=read_depth_raw(self.depths[stamp_ms], index),
                        color=read_color(self.colors[stamp_ms], index))


open_reader = RiseReader


def episode_sources(path: Path) -> list[Path]:
    """One source per episode (all its cameras): the multi-camera reading."""
    return _episodes(Path(path))


def multi_camera_episode_name(source: Path) -> str:
    return Path(source).name


class RiseMultiCameraReader:
    """A RISE episode with all its cameras as one multi-camera episode (see the module docstring)."""

    def __init__(self, source: Path, reference: str | None = None):
        self.source = Path(source)  # <episode>
        self.name = self.source.name
        cameras = _cameras(self.source)
        serials = [c.name.removeprefix(CAMERA_PREFIX) for c in cameras]
        require(bool(serials), "no cam_<serial> folders", self.source)
        reference = reference if reference is not None else serials[0]
        require(reference in serials, f"reference camera {reference} is not a camera of this episode "
                f"(it has {', '.join(serials)})", self.source)
        self.reference_serial = reference
        self.readers = {serial: RiseReader(camera) for serial, camera in zip(serials, cameras)}
        stamp = (self.source / "timestamp.txt").read_text().strip()
        extrinsics_file = _calib_root(self.source) / stamp / "extrinsics.npy"
        missing = [serial for serial, reader in self.readers.items() if reader.extrinsics is None]
        require(not missing, f"missing extrinsics: {extrinsics_file} has no entry for camera(s) {', '.join(missing)} "
                "(fusing cameras needs every camera's extrinsics; without --fuse-cameras each camera becomes its "
                "own episode)", extrinsics_file)
        E_ref = np.asarray(self.readers[reference].extrinsics)
        self.T_ref_camera = {serial: (E_ref @ np.linalg.inv(np.asarray(reader.extrinsics))).tolist()
                             for serial, reader in self.readers.items() if serial != reference}
        self.origin_ms = self.readers[reference].stamps[0]

    def calibration(self) -> StreamCalibration:
        calibration = self.readers[self.reference_serial].calibration()
        calibration.extra["camera_name"] = self.reference_serial
        return calibration

    def frames(self) -> Iterator[Frame]:
        return self.readers[self.reference_serial].frames()

    def extra_cameras(self) -> list[ExtraStream]:
        def stream(reader: RiseReader) -> Callable[[], Iterator[Frame]]:
            return lambda: reader.frames(self.origin_ms)

        return [ExtraStream(serial, reader.calibration(), self.T_ref_camera[serial], stream(reader))
                for serial, reader in self.readers.items() if serial != self.reference_serial]


def write_episode(reader, task_root: Path, episode: str, serial: str, calib_stamp: str = "1700000000000",
                  extrinsics: np.ndarray | None = None) -> Path:
    """Write any reader's frames in the RISE layout (for RISE users and for the round-trip tests).

    Called once per camera of an episode; `extrinsics` (4x4, marker -> this camera) is added to the
    calibration's `extrinsics.npy`."""
    import cv2

    calibration = reader.calibration()
    cam = calibration.camera
    calib = task_root / "calib" / calib_stamp
    calib.mkdir(parents=True, exist_ok=True)
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
    table = np.load(calib / "intrinsics.npy", allow_pickle=True).item() if (calib / "intrinsics.npy").is_file() else {}
    np.save(calib / "intrinsics.npy", np.array(table | {serial: K}, dtype=object), allow_pickle=True)
    if extrinsics is not None:
        path = calib / "extrinsics.npy"
        known = np.load(path, allow_pickle=True).item() if path.is_file() else {}
        np.save(path, np.array(known | {serial: np.asarray(extrinsics, dtype=np.float64)}, dtype=object), allow_pickle=True)
    folder = task_root / "train" / episode
    camera = folder / f"{CAMERA_PREFIX}{serial}"
    (camera / "color").mkdir(parents=True)
    (camera / "depth").mkdir()
    (folder / "timestamp.txt").write_text(calib_stamp + "\n")
    start_ms = 1_700_000_000_000
    for frame in reader.frames():
        name = f"{start_ms + int(round(frame.timestamp * 1000))}.png"
        cv2.imwrite(str(camera / "color" / name), cv2.cvtColor(frame.rgb(), cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(camera / "depth" / name), frame.depth)
    return folder
