"""Azure Kinect `.mkv` recordings (k4arecorder): MJPG colour, 16-bit depth, factory calibration.

Decoded with PyAV (no Azure Kinect SDK). Quirks this reader handles:

- The depth track is `b16g` (16-bit *big-endian* millimetres) in the depth camera's own frame,
  640×576 (NFOV unbinned) and not registered to colour: it is registered here with the factory
  calibration (`ved_data.geometry.registration`), lens distortion of both cameras included.
- The factory calibration is a Matroska attachment (`calibration.json`). PyAV (pinned below 16
  by lerobot) cannot read attachment bytes, so they are dumped with the `ffmpeg` tool
  (`-dump_attachment`); a `calibration.json` beside the recording is used when that fails.
- Its intrinsics are normalised to the full sensor (1024×1024 depth, 4096×3072 colour) and the
  distortion is the rational Brown-Conrady model with p2 stored before p1. The per-mode crop and
  scale are those of the SDK (`transformation_get_mode_specific_camera_calibration`), including
  its half-pixel shift to pixel-centred coordinates (OpenCV's convention).
- Depth pixels beyond the depth lens model's metric radius are invalid (the SDK drops them too).
- Colour and depth of one capture share a timestamp (plus the recording's depth delay): they are
  paired within a tolerance, streaming; MJPG colour bytes are passed through untouched.
"""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from ved_data.capture import CameraModel, Distortion
from ved_data.errors import CaptureError
from ved_data.geometry.camera import CameraIntrinsics, ray_grid
from ved_data.geometry.registration import register_depth
from ved_data.readers.base import DEFAULT_PAIR_TOLERANCE_S, Frame, StreamCalibration, StreamPairer, require

logger = logging.getLogger(__name__)

FORMAT = "azure-kinect"
SUFFIXES = (".mkv",)
CALIBRATION_FILE = "calibration.json"
DEPTH_SCALE_M = 0.001  # the depth track is millimetres
JPEG_START, JPEG_END = b"\xff\xd8", b"\xff\xd9"

#: Per mode: (resolution of the calibration image after binning, crop offset, output size), from the SDK.
COLOR_MODES = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}
DEPTH_MODES = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
}


def detect(path: Path) -> bool:
    path = Path(path)
    if path.is_file():
        return path.suffix.lower() in SUFFIXES
    return path.is_dir() and any(p.suffix.lower() in SUFFIXES for p in path.iterdir())


def sources(path: Path) -> list[Path]:
    path = Path(path)
    return [path] if path.is_file() else sorted(p for p in path.iterdir() if p.suffix.lower() in SUFFIXES)


def _mode_intrinsics(camera: dict, mode: tuple, path: Path) -> tuple[CameraIntrinsics, float]:
    """(intrinsics of this mode, metric radius) from one camera of the factory calibration."""
    (binned_w, binned_h), (crop_x, crop_y), (width, height) = mode
    p = camera["Intrinsics"]["ModelParameters"]
    require(len(p) >= 14, f"calibration of the {camera.get('Purpose')} camera has {len(p)} parameters, expected 14", path)
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _codx, _cody, p2, p1 = p[:14]
    intrinsics = CameraIntrinsics(
        width=width, height=height,
        fx=fx * binned_w, fy=fy * binned_h,
        cx=cx * binned_w - crop_x - 0.5, cy=cy * binned_h - crop_y - 0.5,
        distortion=(k1, k2, p1, p2, k3, k4, k5, k6),  # OpenCV's rational model
    )
    return intrinsics, float(camera.get("MetricRadius") or 0.0)


def _camera(calibration: dict, purpose: str, path: Path) -> dict:
    cameras = calibration.get("CalibrationInformation", {}).get("Cameras", [])
    found = [c for c in cameras if c.get("Purpose") == purpose]
    require(bool(found), f"calibration has no {purpose} camera", path)
    return found[0]


def _extrinsics(camera: dict) -> np.ndarray:
    """4×4 depth camera → this camera (the calibration's Rt is relative to the depth camera, metres)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(camera["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(camera["Rt"]["Translation"], dtype=np.float64)
    return T


def read_attachment(path: Path) -> dict | None:
    """The `calibration.json` attached to the recording, via `ffmpeg -dump_attachment`; None if absent."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / CALIBRATION_FILE
        # ffmpeg dumps the attachment while opening the input, then complains that no output is given.
        subprocess.run([ffmpeg, "-loglevel", "quiet", "-nostdin", "-y", f"-dump_attachment:m:filename:{CALIBRATION_FILE}",
                        str(target), "-i", str(path)], capture_output=True, timeout=60, check=False)
        if not target.is_file() or target.stat().st_size == 0:
            return None
        try:
            return json.loads(target.read_text())
        except ValueError:
            return None


def load_calibration(path: Path) -> dict:
    calibration = read_attachment(path)
    if calibration is not None:
        return calibration
    beside = path.with_name(CALIBRATION_FILE)
    if beside.is_file():
        try:
            return json.loads(beside.read_text())
        except ValueError as error:
            raise CaptureError(f"not valid JSON ({error})", path=beside) from None
    raise CaptureError(f"missing calibration: the recording has no {CALIBRATION_FILE} attachment and there is no "
                       f"{CALIBRATION_FILE} beside it", path=path)


@contextmanager
def _ffmpeg_log() -> Iterator[list[tuple[int, str, str]]]:
    """(level, source, message) of what FFmpeg logs at ERROR or worse meanwhile (PyAV passes none on by default)."""
    import av.logging

    previous, skipped = av.logging.get_level(), av.logging.get_skip_repeated()
    av.logging.set_level(av.logging.ERROR)
    av.logging.set_skip_repeated(False)  # else a second truncated file's message is swallowed as a repeat
    try:
        with av.logging.Capture() as captured:
            yield captured
    finally:
        av.logging.set_level(previous)
        av.logging.set_skip_repeated(skipped)


class AzureKinectReader:
    def __init__(self, source: Path, tolerance: float = DEFAULT_PAIR_TOLERANCE_S):
        import av

        self.source = Path(source)
        self.name = self.source.stem
        self.tolerance = tolerance
        try:
            with av.open(str(self.source)) as container:
                self._tracks = {s.metadata.get("title"): (s.index, dict(s.metadata)) for s in container.streams}
                self._fps = float(container.streams.video[0].average_rate or 30) if container.streams.video else 30.0
                self._meta = dict(container.metadata)
        except av.error.FFmpegError as error:
            raise CaptureError(f"not a readable Matroska recording ({error})", path=self.source) from None
        for title in ("COLOR", "DEPTH"):
            require(title in self._tracks, f"the recording has no {title} track (found: {sorted(t for t in self._tracks if t)})",
                    self.source)
        color_mode = self._tracks["COLOR"][1].get("K4A_COLOR_MODE", "")
        depth_mode = self._tracks["DEPTH"][1].get("K4A_DEPTH_MODE", "")
        fmt, _, resolution = color_mode.partition("_")
        require(fmt == "MJPG", f"colour mode {color_mode!r} is not supported (only MJPG recordings)", self.source)
        require(resolution in COLOR_MODES, f"unknown colour mode {color_mode!r}", self.source)
        require(depth_mode in DEPTH_MODES, f"depth mode {depth_mode!r} is not supported (no depth, or passive IR)", self.source)
        calibration = load_calibration(self.source)
        depth_cam, color_cam = _camera(calibration, "CALIBRATION_CameraPurposeDepth", self.source), \
            _camera(calibration, "CALIBRATION_CameraPurposePhotoVideo", self.source)
        self.depth_intrinsics, radius = _mode_intrinsics(depth_cam, DEPTH_MODES[depth_mode], self.source)
        self.color_intrinsics, _ = _mode_intrinsics(color_cam, COLOR_MODES[resolution], self.source)
        self.T_color_depth = _extrinsics(color_cam) @ np.linalg.inv(_extrinsics(depth_cam))
        ray_x, ray_y = ray_grid(self.depth_intrinsics)
        self.depth_valid = (ray_x**2 + ray_y**2 <= radius**2) if radius > 0 else None
        self.serial = self._meta.get("K4A_DEVICE_SERIAL_NUMBER")
        self.depth_delay_s = int(self._meta.get("K4A_DEPTH_DELAY_NS", "0") or 0) * 1e-9

    def calibration(self) -> StreamCalibration:
        K = self.color_intrinsics
        camera = CameraModel(width=K.width, height=K.height, fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy,
                             distortion=Distortion(coeffs=list(K.distortion or ())))
        extra = {"source_format": FORMAT, "device_serial": self.serial}
        return StreamCalibration(camera, DEPTH_SCALE_M, self._fps, {k: v for k, v in extra.items() if v})

    def frames(self) -> Iterator[Frame]:
        import av

        color_index, depth_index = self._tracks["COLOR"][0], self._tracks["DEPTH"][0]
        shape = (self.depth_intrinsics.height, self.depth_intrinsics.width)
        pairer = StreamPairer(self.tolerance)
        count = 0
        with _ffmpeg_log() as log, av.open(str(self.source)) as container:
            # The IR track too: a recording cut inside its last IR frame is truncated as well.
            raw_sizes = {s.index: 2 * s.codec_context.width * s.codec_context.height
                         for s in container.streams.video if s.index != color_index}
            try:
                for packet in container.demux(list(container.streams.video)):
                    if packet.size == 0 or packet.pts is None:  # demuxer's flush packets
                        continue
                    stamp = float(packet.pts * packet.time_base)
                    if packet.stream.index not in (color_index, depth_index):
                        require(packet.size == raw_sizes[packet.stream.index],
                                f"{packet.stream.metadata.get('title', 'video')} packet at {stamp:.6f} s has {packet.size} "
                                f"bytes, expected {raw_sizes[packet.stream.index]} (truncated recording?)", self.source, count)
                        continue
                    data = bytes(packet)
                    if packet.stream.index == color_index:
                        require(data.startswith(JPEG_START) and data.rstrip(b"\x00").endswith(JPEG_END),
                                f"colour packet at {stamp:.6f} s is truncated (no JPEG end marker)", self.source, count)
                        pair = pairer.push("color", stamp, data)
                    else:
                        require(len(data) == 2 * shape[0] * shape[1],
                                f"depth packet at {stamp:.6f} s has {len(data)} bytes, expected {2 * shape[0] * shape[1]} "
                                "(truncated recording?)", self.source, count)
                        pair = pairer.push("depth", stamp - self.depth_delay_s, data)
                    if pair is not None:
                        color_stamp, jpeg, depth_bytes = pair
                        depth = np.frombuffer(depth_bytes, dtype=">u2").reshape(shape).astype(np.uint16)
                        registered = register_depth(depth, self.depth_intrinsics, self.color_intrinsics,
                                                    self.T_color_depth, DEPTH_SCALE_M, self.depth_valid)
                        yield Frame(timestamp=color_stamp, depth=registered, color_jpeg=jpeg)
                        count += 1
            except av.error.FFmpegError as error:
                raise CaptureError(f"recording cannot be read past frame {count} ({error})", path=self.source, frame=count) from None
            # The demuxer drops a packet cut short by the end of the file and only logs it.
            ended = [message for _, _, message in log if "ended prematurely" in message]
            require(not ended, f"recording is truncated after frame {count - 1} (demuxer: "
                    f"{ended[0].strip() if ended else ''})", self.source, count)
        unpaired = pairer.finish()
        if any(unpaired.values()):
            logger.warning("%s: %d colour and %d depth frame(s) had no partner within %.0f ms and were dropped",
                           self.source, unpaired["color"], unpaired["depth"], self.tolerance * 1000)


open_reader = AzureKinectReader
