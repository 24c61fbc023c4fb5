"""Write any reader's recording as the project's own raw layout, frame by frame, atomically.

The episode folder is written under a temporary name and renamed into place only when every
frame and `capture.json` are written, so a recording that turns out truncated half-way leaves
no partial episode behind (the error names the file and frame). A `.source.json` stamp records
which recording made the folder (its path, the sizes and modification times of its files, the
format, the reader options, the converter version), so converting again skips recordings that
have not changed: the converted frames keep their modification times and everything downstream
stays cached. A recording that was damaged since loses its earlier conversion.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ved_data.capture import CAMERAS_DIR, CAPTURE_FILE, CAPTURE_SCHEMA_VERSION, COLOR_DIR, DEPTH_DIR, CaptureMeta, ExtraCamera
from ved_data.errors import CaptureError
from ved_data.readers.base import CameraSelection, CaptureReader, StreamCalibration
from ved_data.workspace import temporary_name

logger = logging.getLogger(__name__)

SOURCE_STAMP = ".source.json"
#: Bump when what the converter writes changes (forces re-conversion of every stamped folder).
CONVERTER_VERSION = 1
#: zlib level 1: PNG is lossless at every level, and level 1 writes faster than OpenCV's default (3)
#: for files a little larger.
PNG_COMPRESSION = 1
LOG_EVERY_FRAMES = 100


def source_stamp(source: Path, fmt: str, options: dict | None = None) -> dict:
    """What a converted folder was made from; a folder recording holds its files' sizes and times too."""
    source = Path(source)
    files = sorted(p for p in source.rglob("*") if p.is_file()) if source.is_dir() else [source]
    stats = [(str(p.relative_to(source)) if source.is_dir() else p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files]
    return {"source": str(Path(os.path.abspath(source))), "files": [list(s) for s in stats], "format": fmt,
            "options": options or {}, "converter_version": CONVERTER_VERSION}


def is_current(folder: Path, stamp: dict) -> bool:
    """Whether `folder` is a finished conversion of exactly this recording."""
    try:
        return json.loads((folder / SOURCE_STAMP).read_text()) == stamp and (folder / CAPTURE_FILE).is_file()
    except (OSError, ValueError):
        return False


def _write_frames(frames, folder: Path, calibration: StreamCalibration, reader: CaptureReader, what: str) -> list[float]:
    """Stream frames into `folder`/color|depth (created); their timestamps. `what` names the camera in messages."""
    expected = (calibration.camera.height, calibration.camera.width)
    (folder / COLOR_DIR).mkdir(parents=True)
    (folder / DEPTH_DIR).mkdir()
    timestamps: list[float] = []
    for index, frame in enumerate(frames):
        if frame.depth.shape != expected or frame.depth.dtype != np.uint16:
            raise CaptureError(f"{what}depth is {frame.depth.dtype} {frame.depth.shape[::-1]} but the calibration says "
                               f"uint16 {expected[::-1]}", path=reader.source, frame=index)
        if frame.color_jpeg is not None:
            (folder / COLOR_DIR / f"{index:06d}.jpg").write_bytes(frame.color_jpeg)
        else:
            if frame.color is None or frame.color.shape[:2] != expected:
                raise CaptureError(f"{what}colour frame missing or not {expected[1]}x{expected[0]}", path=reader.source, frame=index)
            cv2.imwrite(str(folder / COLOR_DIR / f"{index:06d}.png"), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
        cv2.imwrite(str(folder / DEPTH_DIR / f"{index:06d}.png"), frame.depth, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
        timestamps.append(frame.timestamp)
        if (index + 1) % LOG_EVERY_FRAMES == 0:
            logger.info("%s: %s%d frames converted", reader.name, what, index + 1)
    if not timestamps:
        raise CaptureError(f"the recording holds no paired colour + depth frame{' of ' + what.strip(': ') if what else ''}",
                           path=reader.source)
    return timestamps


def write_episode(reader: CaptureReader, folder: Path, stamp: dict | None = None) -> int:
    """Stream `reader`'s frames into `folder` (the raw layout); returns the number of frames.

    A multi-camera reader's extra cameras (`extra_cameras()`) are written under `cameras/<name>/`
    and listed in `capture.json`. Raises `CaptureError` (and leaves nothing at `folder`) if the
    recording is bad anywhere.
    """
    folder = Path(folder)
    calibration = reader.calibration()
    tmp = folder.with_name(temporary_name(folder.name))
    tmp.mkdir(parents=True)
    try:
        timestamps = _write_frames(reader.frames(), tmp, calibration, reader, "")
        cameras = []
        for stream in getattr(reader, "extra_cameras", lambda: [])():
            stamps = _write_frames(stream.frames(), tmp / CAMERAS_DIR / stream.name, stream.calibration, reader,
                                   f"camera {stream.name}: ")
            cameras.append(ExtraCamera(name=stream.name, camera=stream.calibration.camera,
                                       depth_scale=stream.calibration.depth_scale, T_ref_camera=stream.T_ref_camera,
                                       timestamps=stamps, **stream.calibration.extra))
        meta = CaptureMeta(
            schema_version=CAPTURE_SCHEMA_VERSION,
            camera=calibration.camera,
            depth_scale=calibration.depth_scale,
            depth_registered_to_color=True,
            fps=calibration.fps,
            timestamps=timestamps,
            # The readers pair colour and depth by timestamp already: ingest need not estimate an offset.
            **({"depth_frame_offset": 0} | calibration.extra | ({"cameras": cameras} if cameras else {})),
        )
        (tmp / CAPTURE_FILE).write_text(meta.model_dump_json(indent=2, exclude_none=True))
        if stamp is not None:
            (tmp / SOURCE_STAMP).write_text(json.dumps(stamp, indent=2))
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    logger.info("%s: %d frames from %s", reader.name, len(timestamps), reader.source)
    return len(timestamps)


@dataclass
class ConversionReport:
    """What converting one input did: episode folders written or found current, and the failures."""

    folders: list[Path] = field(default_factory=list)
    converted: list[str] = field(default_factory=list)
    current: list[str] = field(default_factory=list)
    failures: list[tuple[str, str]] = field(default_factory=list)  # (episode, reason)


def _convert_one(recording: Path, folder: Path, fmt: str, topics: dict[str, str] | None, stamp: dict,
                 cameras: CameraSelection | None = None) -> str | None:
    """Convert one recording (in this process or a worker); the error message, or None."""
    from ved_data.readers import FORMATS, open_reader

    try:
        write_episode(open_reader(Path(recording), FORMATS[fmt], topics, cameras), folder, stamp)
    except CaptureError as error:
        return str(error)
    return None


def convert_input(
    source: Path,
    destination: Path,
    fmt: str | None = None,
    topics: dict[str, str] | None = None,
    prune: bool = False,
    jobs: int = 1,
    cameras: CameraSelection | None = None,
) -> ConversionReport:
    """Convert every recording under `source` into one episode folder each under `destination`.

    A recording that cannot be read fails alone (its reason in the report, no folder left for
    it, an earlier conversion of it removed); the others are converted, in `jobs` processes. With
    `prune`, episode folders that this converter wrote for recordings no longer in `source` are
    removed (the workspace's own converted root, not a user's folder). `cameras` (fuse=True) reads
    each multi-camera recording as one episode with extra cameras, where the format can.
    """
    from ved_data.readers import resolve_format
    from ved_data.workspace import remove_leftovers

    source = Path(os.path.abspath(source))
    reader_format = resolve_format(source, fmt)
    destination.mkdir(parents=True, exist_ok=True)
    remove_leftovers(destination)  # half-written episodes of an interrupted conversion
    report = ConversionReport()
    fuse = cameras is not None and cameras.fuse
    if fuse and reader_format.multi_camera is None:
        raise CaptureError(f"{reader_format.name} recordings hold one camera each: --fuse-cameras / --reference-camera "
                           "apply to the rise and folder formats", path=source)
    list_sources, episode_name = ((reader_format.multi_camera.sources, reader_format.multi_camera.episode_name) if fuse
                                  else (reader_format.sources, reader_format.episode_name))
    sources = [Path(s) for s in list_sources(source)]
    if not sources:
        raise CaptureError(f"no {reader_format.name} recordings found", path=source)
    names = [episode_name(s) for s in sources]
    if len(set(names)) != len(names):
        raise CaptureError(f"two recordings would become the same episode name ({sorted(names)})", path=source)
    options = ({"topics": topics} if topics else {}) | (cameras.as_options() if cameras else {}) or None
    pending: list[tuple[str, Path, Path, dict]] = []
    for recording, name in zip(sources, names):
        folder, stamp = destination / name, source_stamp(recording, reader_format.name, options)
        if is_current(folder, stamp):
            report.current.append(name)
        else:
            pending.append((name, recording, folder, stamp))
    if jobs > 1 and len(pending) > 1:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            errors = list(pool.map(_convert_one, *zip(*[(r, f, reader_format.name, topics, s, cameras)
                                                        for _, r, f, s in pending])))
    else:
        errors = [_convert_one(r, f, reader_format.name, topics, s, cameras) for _, r, f, s in pending]
    for (name, _, folder, _), error in zip(pending, errors):
        if error is None:
            report.converted.append(name)
            continue
        logger.warning("%s: cannot be converted: %s", name, error)
        report.failures.append((name, error))
        if (folder / SOURCE_STAMP).is_file():  # an earlier conversion of what is now a bad recording
            shutil.rmtree(folder)
    failed = {name for name, _ in report.failures}
    report.folders = [destination / name for name in names if name not in failed]
    if prune:
        for stale in (p for p in destination.iterdir() if p.is_dir() and p.name not in names and (p / SOURCE_STAMP).is_file()):
            logger.info("removing %s: its recording is no longer in %s", stale.name, source)
            shutil.rmtree(stale)
    return report
