"""Intel RealSense recordings through the official SDK (`pyrealsense2` playback; no camera needed).

The SDK's recorder writes ROS 1 `.bag` files (SDK ≤ 2.56) or, since 2.57, a ROS 2 sqlite file
`.db3` with the same `/device_0/...` topics. Quirks this reader handles:

- The SDK's pipeline drops the first frameset of a playback (its syncer learns the streams on
  the first frames and hands them out alone). So frames are read per sensor into one queue, in
  recording order, and colour and depth are paired here by timestamp; every recorded frame
  arrives.
- Depth not yet in the colour camera's geometry (other intrinsics or non-identity extrinsics) is
  aligned with the SDK's own `rs.align` on a frameset built from the pair. Depth that already is
  (a recording of `aligned_depth_to_color`, or of a registered capture) is passed through:
  `rs.align` is not the identity there (it re-splats the pixels) and would change it.
- Intrinsics, distortion and depth scale come from the stream profiles (the scale is the depth
  sensor's float32 option: kept as its shortest decimal, 0.001 rather than 0.0010000000475).
  Brown-Conrady distortion is OpenCV's; the inverse Brown-Conrady model of some colour streams
  has no OpenCV equivalent: a warning, and the coefficients are dropped.
- Dropped frames (gaps in a stream's frame numbers) and repeated frames (a number seen again)
  are counted, logged and written to `capture.json` (`dropped_frames`, `repeated_frames`).
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ved_data.capture import CameraModel, Distortion
from ved_data.errors import CaptureError
from ved_data.readers.base import DEFAULT_PAIR_TOLERANCE_S, Frame, StreamCalibration, StreamPairer, require

logger = logging.getLogger(__name__)

FORMAT = "realsense"
SUFFIXES = (".bag", ".db3")
TOPIC_PREFIX = "/device_0/"
QUEUE_FRAMES = 8  # frames the playback may run ahead of the reader (fewer than a sensor's frame pool, 16)
POLL_S = 0.2


def _db3_topics(path: Path) -> list[str]:
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            return [row[0] for row in db.execute("SELECT name FROM topics")]
    except sqlite3.Error:
        return []


def is_recording(path: Path) -> bool:
    path = Path(path)
    if not path.is_file() or path.suffix not in SUFFIXES:
        return False
    if path.suffix == ".db3":
        return any(t.startswith(TOPIC_PREFIX) for t in _db3_topics(path))
    from ved_data.readers.rosbag import _bag_topics

    return any(t.startswith(TOPIC_PREFIX) for t in _bag_topics(path))


def detect(path: Path) -> bool:
    path = Path(path)
    return is_recording(path) or (path.is_dir() and any(is_recording(p) for p in path.iterdir()))


def sources(path: Path) -> list[Path]:
    path = Path(path)
    return [path] if path.is_file() else sorted(p for p in path.iterdir() if is_recording(p))


def _camera_model(intrinsics, source: Path) -> CameraModel:
    import pyrealsense2 as rs

    coeffs = [float(c) for c in intrinsics.coeffs]
    distortion = None
    if any(coeffs):
        if intrinsics.model in (rs.distortion.brown_conrady, rs.distortion.modified_brown_conrady):
            distortion = Distortion(coeffs=coeffs)
        else:
            logger.warning("%s: colour distortion model %s has no OpenCV equivalent; coefficients %s dropped",
                           source, intrinsics.model, coeffs)
    return CameraModel(width=intrinsics.width, height=intrinsics.height, fx=intrinsics.fx, fy=intrinsics.fy,
                       cx=intrinsics.ppx, cy=intrinsics.ppy, distortion=distortion)


class RealSenseReader:
    def __init__(self, source: Path, tolerance: float = DEFAULT_PAIR_TOLERANCE_S):
        import pyrealsense2 as rs

        self.source = Path(source)
        self.name = self.source.stem
        self.tolerance = tolerance
        require(self.source.is_file(), "recording does not exist", self.source)
        try:
            device = rs.context().load_device(str(self.source))
            profiles = {}
            for sensor in device.query_sensors():
                for profile in sensor.get_stream_profiles():
                    profiles.setdefault(profile.stream_type(), (sensor, profile.as_video_stream_profile()))
        except RuntimeError as error:
            raise CaptureError(f"not a readable RealSense recording ({error})", path=self.source) from None
        found = sorted(str(s).removeprefix("stream.") for s in profiles)
        require(rs.stream.color in profiles and rs.stream.depth in profiles,
                f"a RealSense recording needs colour and depth streams; it holds {found}", self.source)
        self._device, self._rs = device, rs
        self._color_sensor, self._color_profile = profiles[rs.stream.color]
        self._depth_sensor, self._depth_profile = profiles[rs.stream.depth]
        scale = self._depth_sensor.as_depth_sensor().get_depth_scale()
        self.depth_scale = float(str(np.float32(scale)))
        color_k, depth_k = self._color_profile.get_intrinsics(), self._depth_profile.get_intrinsics()
        try:
            extrinsics = self._depth_profile.get_extrinsics_to(self._color_profile)
            identity = np.allclose(extrinsics.rotation, np.eye(3).reshape(-1)) and np.allclose(extrinsics.translation, 0)
        except RuntimeError:  # a recording without depth → colour extrinsics: only usable if already registered
            identity = None
        same_geometry = (
            (color_k.width, color_k.height, color_k.fx, color_k.fy, color_k.ppx, color_k.ppy, list(color_k.coeffs))
            == (depth_k.width, depth_k.height, depth_k.fx, depth_k.fy, depth_k.ppx, depth_k.ppy, list(depth_k.coeffs))
        )
        require(identity is not None or same_geometry, "the recording holds no depth → colour extrinsics and its depth "
                "is not in the colour camera's geometry: it cannot be aligned", self.source)
        self.needs_align = not (same_geometry and identity is not False)
        self.camera = _camera_model(color_k, self.source)
        self.fps = float(self._color_profile.fps())
        self.dropped = {"color": 0, "depth": 0}
        self.repeated = {"color": 0, "depth": 0}
        extra = {"source_format": FORMAT, "depth_aligned_by": "rs.align" if self.needs_align else "recording"}
        self._calibration = StreamCalibration(self.camera, self.depth_scale, self.fps, extra)

    def calibration(self) -> StreamCalibration:
        """The streams' calibration; after `frames` its `extra` also holds the drop / repeat counts."""
        return self._calibration

    def _color_rgb(self, frame, index: int) -> np.ndarray:
        rs = self._rs
        fmt = frame.get_profile().format()
        data = np.asanyarray(frame.get_data())
        conversions = {rs.format.rgb8: None, rs.format.bgr8: cv2.COLOR_BGR2RGB, rs.format.rgba8: cv2.COLOR_RGBA2RGB,
                       rs.format.bgra8: cv2.COLOR_BGRA2RGB, rs.format.yuyv: cv2.COLOR_YUV2RGB_YUYV}
        require(fmt in conversions, f"colour format {fmt} is not supported (rgb8, bgr8, rgba8, bgra8, yuyv)",
                self.source, index)
        code = conversions[fmt]
        return data.copy() if code is None else cv2.cvtColor(data, code)

    def _played_frames(self) -> Iterator:
        """Every recorded colour and depth frame, in recording order, with drop / repeat counts.

        The sensors hand their frames to a small bounded Python queue from the SDK's thread: when
        the reader is slower than the playback, `put` blocks that thread (releasing the GIL) and
        the playback waits. With an SDK `frame_queue` instead, a reader slower than the playback hung
        for good once the queued frames exhausted the sensors' frame pools (observed: the reading
        thread never got the GIL back from a sleep).
        """
        rs = self._rs
        playback = self._device.as_playback()
        playback.set_real_time(False)
        played: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        closing = threading.Event()

        def receive(frame) -> None:
            if not closing.is_set():
                played.put(frame)

        sensors = [(self._color_sensor, self._color_profile), (self._depth_sensor, self._depth_profile)]
        last = {"color": None, "depth": None}
        for sensor, profile in sensors:
            sensor.open(profile)
        # Playback begins when the first sensor starts: paused, the second one misses nothing.
        playback.pause()
        for sensor, _ in sensors:
            sensor.start(receive)
        playback.resume()
        try:
            while True:
                try:
                    frame = played.get(timeout=POLL_S)
                except queue.Empty:
                    if playback.current_status() == rs.playback_status.stopped:
                        return
                    continue
                kind = "color" if frame.get_profile().stream_type() == rs.stream.color else "depth"
                number = frame.get_frame_number()
                previous = last[kind]
                if previous is not None and number <= previous:
                    self.repeated[kind] += 1
                    continue
                if previous is not None and number > previous + 1:
                    self.dropped[kind] += number - previous - 1
                last[kind] = number
                yield kind, frame
        finally:
            closing.set()  # a callback blocked on the full queue returns once it is drained
            while True:
                try:
                    played.get_nowait()
                except queue.Empty:
                    break
            for sensor, _ in sensors:
                sensor.stop()
            for sensor, _ in sensors:
                sensor.close()

    def frames(self) -> Iterator[Frame]:
        rs = self._rs
        pairer = StreamPairer(self.tolerance)
        align = rs.align(rs.stream.color) if self.needs_align else None
        pending: dict[str, object] = {}

        def combine(_frame, source) -> None:  # a frameset of the pair, the input `rs.align` takes
            source.frame_ready(source.allocate_composite_frame([pending["depth"], pending["color"]]))

        block = rs.processing_block(combine)
        framesets = rs.frame_queue(2, keep_frames=True)
        block.start(framesets)
        first = None
        count = 0
        try:
            for kind, frame in self._played_frames():
                pair = pairer.push(kind, frame.get_timestamp() / 1000.0, frame)
                if pair is None:
                    continue
                stamp, color, depth = pair
                if align is not None:
                    pending["depth"], pending["color"] = depth, color
                    block.invoke(depth)
                    ok, composite = framesets.try_wait_for_frame(1000)
                    require(ok, "the SDK did not return the frameset to align", self.source, count)
                    depth = align.process(composite.as_frameset()).get_depth_frame()
                depth_image = np.asanyarray(depth.get_data()).copy()
                first = stamp if first is None else first
                yield Frame(timestamp=stamp - first, depth=depth_image, color=self._color_rgb(color, count))
                count += 1
        except RuntimeError as error:
            raise CaptureError(f"recording cannot be read past frame {count} ({error})", path=self.source,
                               frame=count) from None
        unpaired = pairer.finish()
        self._calibration.extra.update(dropped_frames=dict(self.dropped), repeated_frames=dict(self.repeated))
        for kind in ("color", "depth"):
            if self.dropped[kind] or self.repeated[kind] or unpaired[kind]:
                logger.warning("%s: %s stream: %d frame(s) dropped, %d repeated, %d without a partner",
                               self.source, kind, self.dropped[kind], self.repeated[kind], unpaired[kind])


open_reader = RealSenseReader


def write_recording(reader, path: Path, depth_camera: CameraModel | None = None, depth_of=None) -> int:
    """Record any reader's frames into a RealSense file with the SDK's own recorder (`rs.software_device`).

    The SDK chooses the container from the suffix it accepts (2.59: `.db3` only). `depth_camera`
    (with `depth_of(frame) -> uint16 image` for it) records depth from another geometry than
    colour, so that playback has to align it. Returns the frame count.
    """
    import pyrealsense2 as rs

    calibration = reader.calibration()

    def intrinsics(camera: CameraModel):
        k = rs.intrinsics()
        k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy
        k.model = rs.distortion.brown_conrady
        k.coeffs = (list(camera.distortion.coeffs) + [0.0] * 5)[:5] if camera.distortion else [0.0] * 5
        return k

    def stream(kind, uid: int, camera: CameraModel, bpp: int, fmt):
        s = rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height = kind, 0, uid, camera.width, camera.height
        s.fps, s.bpp, s.fmt, s.intrinsics = int(round(calibration.fps)), bpp, fmt, intrinsics(camera)
        return s

    depth_camera = depth_camera or calibration.camera
    device = rs.software_device()
    depth_sensor, color_sensor = device.add_sensor("Depth"), device.add_sensor("Color")
    depth_profile = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, depth_camera, 2, rs.format.z16))
    color_profile = color_sensor.add_video_stream(stream(rs.stream.color, 1, calibration.camera, 3, rs.format.rgb8))
    depth_sensor.add_read_only_option(rs.option.depth_units, calibration.depth_scale)
    identity = rs.extrinsics()
    identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, identity)  # both cameras at one optical centre
    device.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), device)
    sink = rs.frame_queue(4)
    for sensor, profile in ((depth_sensor, depth_profile), (color_sensor, color_profile)):
        sensor.open(profile)
        sensor.start(sink)
    count = 0
    for count, frame in enumerate(reader.frames(), start=1):
        number = int(round(frame.timestamp * calibration.fps)) + 1  # a hardware counter: a missing frame leaves a gap
        depth = np.ascontiguousarray(depth_of(frame) if depth_of else frame.depth, dtype=np.uint16)
        color = np.ascontiguousarray(frame.rgb())
        for sensor, profile, pixels, bpp in ((depth_sensor, depth_profile, depth, 2), (color_sensor, color_profile, color, 3)):
            video = rs.software_video_frame()
            video.pixels, video.bpp, video.stride = pixels, bpp, pixels.shape[1] * bpp
            video.timestamp, video.domain, video.frame_number = frame.timestamp * 1000.0, rs.timestamp_domain.hardware_clock, number
            video.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(video)
        while sink.poll_for_frame():  # nobody consumes the live frames; the recorder has them
            pass
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    del recorder  # the file is finished when the recorder goes
    return count
