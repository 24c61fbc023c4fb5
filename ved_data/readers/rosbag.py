"""ROS 2 bags (a folder with `metadata.yaml`) and ROS 1 `.bag` files, read with `rosbags` (no ROS install).

Colour is a `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or a JPEG `CompressedImage`
topic; depth a `sensor_msgs/Image` in 16UC1 / mono16 (millimetres) or 32FC1 (metres, stored as
millimetres); intrinsics from the colour topic's `CameraInfo` (plumb_bob / rational_polynomial
distortion). Quirks:

- Topics are detected when unambiguous (one depth-named image topic, one other image topic; an
  `aligned_depth_to_color` topic wins over raw depth, its `camera_info` beside the colour topic);
  otherwise `--topic color=... --topic depth=... --topic info=...` chooses. A named topic that is
  not in the bag is an error that lists the bag's image topics.
- Depth already registered to colour (same size and frame id, e.g. RealSense's
  `aligned_depth_to_color`) is used as it is. Depth in its own camera is registered into colour
  (`ved_data.geometry.registration`) with the depth topic's `CameraInfo` and the depth → colour
  pose composed from the bag's `/tf_static` and `/tf` messages; without a TF path between the
  two frames the bag fails with the frames it has.
- Frames are paired by header stamp within a tolerance, streaming; timestamps are the colour
  header stamps relative to the first, the first's absolute time kept as `start_time_unix`.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ved_data.capture import CameraModel, Distortion
from ved_data.errors import CaptureError
from ved_data.geometry.registration import register_depth
from ved_data.readers.base import DEFAULT_PAIR_TOLERANCE_S, Frame, StreamCalibration, StreamPairer, require

logger = logging.getLogger(__name__)

FORMAT_ROS2, FORMAT_ROS1 = "ros2", "ros1"
IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/Image"}
COMPRESSED_TYPES = {"sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}
INFO_TYPES = {"sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo"}
DEPTH_SCALE_M = 0.001
COLOR_CONVERSIONS = {"rgb8": None, "bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB,
                     "mono8": cv2.COLOR_GRAY2RGB}
OPENCV_DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")  # the ROS names of OpenCV's own model
PLACEHOLDER_FPS = 30.0
TOPIC_KINDS = ("color", "depth", "info", "depth_info")
TF_TYPES = {"tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage"}
REALSENSE_TOPIC_PREFIX = "/device_0/"  # what the RealSense SDK's recorder writes (ved_data.readers.realsense)


def is_ros2_bag(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / "metadata.yaml").is_file()


def _bag_topics(path: Path) -> list[str]:
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([Path(path)]) as reader:
            return [c.topic for c in reader.connections]
    except Exception:  # noqa: BLE001 - any unreadable bag is "not this format" for detection
        return []


def is_ros1_bag(path: Path) -> bool:
    """A ROS 1 `.bag` that is not a RealSense SDK recording (those go to the RealSense reader)."""
    path = Path(path)
    if not (path.is_file() and path.suffix == ".bag"):
        return False
    return not any(t.startswith(REALSENSE_TOPIC_PREFIX) for t in _bag_topics(path))


def detect_ros2(path: Path) -> bool:
    path = Path(path)
    return is_ros2_bag(path) or (path.is_dir() and any(is_ros2_bag(p) for p in path.iterdir()))


def sources_ros2(path: Path) -> list[Path]:
    path = Path(path)
    return [path] if is_ros2_bag(path) else sorted(p for p in path.iterdir() if is_ros2_bag(p))


def detect_ros1(path: Path) -> bool:
    path = Path(path)
    return is_ros1_bag(path) or (path.is_dir() and any(is_ros1_bag(p) for p in path.iterdir()))


def sources_ros1(path: Path) -> list[Path]:
    path = Path(path)
    return [path] if path.is_file() else sorted(p for p in path.iterdir() if is_ros1_bag(p))


def _stamp(message) -> float:
    """Header stamp in seconds (rosbags gives ROS 1 and ROS 2 times the same sec / nanosec fields)."""
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def _field(message, *names):
    for name in names:
        if hasattr(message, name):
            return getattr(message, name)
    raise AttributeError(names[0])


def _without_compressed(topic: str) -> str:
    return topic.removesuffix("/compressed")


def choose_topics(types: dict[str, str], chosen: dict[str, str], source: Path) -> dict[str, str]:
    """Colour, depth and camera-info topics: those `chosen` (checked to exist), the rest detected.

    Detection, as the RealSense and Azure Kinect ROS drivers name their topics: depth = the one
    image topic named `depth` (an `aligned` one preferred); colour = the one other image topic,
    `color` / `rgb` names preferred over infrared, a raw image over its `/compressed` twin;
    camera info = the `CameraInfo` topic in the colour topic's namespace. Anything ambiguous is
    an error listing the candidates and the option that settles it.
    """
    infos = sorted(t for t, m in types.items() if m in INFO_TYPES)
    images = sorted(t for t, m in types.items() if m in IMAGE_TYPES | COMPRESSED_TYPES)
    unknown = set(chosen) - set(TOPIC_KINDS)
    require(not unknown, f"unknown topic kind(s) {sorted(unknown)}: use {', '.join(k + '=' for k in TOPIC_KINDS)}", source)
    for kind, topic in chosen.items():
        require(topic in types, f"topic {topic!r} ({kind}) is not in the bag; its image topics are {images}, "
                f"camera-info topics {infos}", source)
    if "depth" not in chosen:
        depth = [t for t in images if "depth" in t.lower()]
        depth = [t for t in depth if "aligned" in t.lower()] or depth
        depth = [t for t in depth if not t.endswith("/compressed")] or depth
        require(len(depth) == 1, f"cannot tell the depth topic: candidates {depth or images}; "
                "name it with --topic depth=TOPIC", source)
        chosen["depth"] = depth[0]
    if "color" not in chosen:
        color = [t for t in images if "depth" not in t.lower()]
        color = [t for t in color if "color" in t.lower() or "rgb" in t.lower()] or color
        color = [t for t in color if not (t.endswith("/compressed") and _without_compressed(t) in color)]
        require(len(color) == 1, f"cannot tell the colour topic: candidates {color or images}; "
                "name it with --topic color=TOPIC", source)
        chosen["color"] = color[0]
    if "info" not in chosen:
        namespace = _without_compressed(chosen["color"]).rsplit("/", 1)[0]
        beside = [t for t in infos if t.rsplit("/", 1)[0] == namespace]
        require(bool(beside), f"missing calibration: no CameraInfo topic beside the colour topic {chosen['color']!r} "
                f"(camera-info topics: {infos}); name one with --topic info=TOPIC", source)
        chosen["info"] = beside[0]
    require(types[chosen["info"]] in INFO_TYPES, f"topic {chosen['info']!r} is a {types[chosen['info']]}, "
            "not a sensor_msgs/CameraInfo", source)
    return chosen


class RosBagReader:
    def __init__(self, source: Path, topics: dict[str, str] | None = None, tolerance: float = DEFAULT_PAIR_TOLERANCE_S):
        from rosbags.highlevel import AnyReader

        self.source = Path(source)
        self.name = self.source.stem if self.source.is_file() else self.source.name
        self.tolerance = tolerance
        self._reader_cls = AnyReader
        try:
            with AnyReader([self.source]) as reader:
                self._types = {c.topic: c.msgtype for c in reader.connections}
        except Exception as error:  # noqa: BLE001 - rosbags raises its own error classes per storage
            raise CaptureError(f"not a readable ROS bag ({type(error).__name__}: {error})", path=self.source) from None
        self.topics = choose_topics(self._types, dict(topics or {}), self.source)
        self._calibration: StreamCalibration | None = None

    def calibration(self) -> StreamCalibration:
        if self._calibration is not None:
            return self._calibration
        with self._reader_cls([self.source]) as reader:
            connections = [c for c in reader.connections if c.topic == self.topics["info"]]
            for connection, _, raw in reader.messages(connections=connections):
                info = reader.deserialize(raw, connection.msgtype)
                break
            else:
                raise CaptureError(f"missing calibration: camera-info topic {self.topics['info']!r} holds no message",
                                   path=self.source)
        camera = self._camera_model(info, self.topics["info"])
        extra = {"source_format": FORMAT_ROS2 if is_ros2_bag(self.source) else FORMAT_ROS1,
                 "topics": dict(self.topics), "frame_id": info.header.frame_id}
        # A bag declares no frame rate: this placeholder is replaced by the median frame interval once
        # `frames` has streamed the recording (before the converter writes capture.json).
        self._calibration = StreamCalibration(camera, DEPTH_SCALE_M, PLACEHOLDER_FPS, extra)
        return self._calibration

    def _camera_model(self, info, topic: str) -> CameraModel:
        K = np.asarray(_field(info, "k", "K"), dtype=np.float64).reshape(3, 3)
        coeffs = [float(c) for c in _field(info, "d", "D")]
        require(K[0, 0] > 0 and K[1, 1] > 0, f"camera info on {topic!r} has no focal length (K = {K.tolist()})", self.source)
        model = info.distortion_model
        require(not any(coeffs) or model in OPENCV_DISTORTION_MODELS, f"camera info on {topic!r} uses the "
                f"{model!r} distortion model; supported: {', '.join(OPENCV_DISTORTION_MODELS)}", self.source)
        distortion = Distortion(coeffs=(coeffs + [0.0] * 4)[: max(4, len(coeffs))]) if any(coeffs) else None
        return CameraModel(width=int(info.width), height=int(info.height), fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                           distortion=distortion)

    def _color(self, message, msgtype: str, index: int) -> tuple[np.ndarray | None, bytes | None]:
        if msgtype in COMPRESSED_TYPES:
            data = bytes(message.data)
            require(data.startswith(b"\xff\xd8"), f"compressed colour on {self.topics['color']!r} is "
                    f"{message.format!r}, not JPEG", self.source, index)
            return None, data
        encoding = message.encoding.lower()
        require(encoding in COLOR_CONVERSIONS, f"colour encoding {message.encoding!r} is not supported "
                f"({sorted(COLOR_CONVERSIONS)})", self.source, index)
        channels = 1 if encoding == "mono8" else (4 if encoding.endswith("a8") else 3)
        image = self._pixels(message, np.uint8, channels, index)
        code = COLOR_CONVERSIONS[encoding]
        return (image.copy() if code is None else cv2.cvtColor(image, code)), None

    def _pixels(self, message, dtype, channels: int, index: int) -> np.ndarray:
        item = np.dtype(dtype).itemsize * channels
        data = np.asarray(message.data, dtype=np.uint8)
        require(data.size >= message.step * message.height and message.step >= message.width * item,
                f"image message has {data.size} bytes for {message.width}x{message.height} (step {message.step}): truncated",
                self.source, index)
        rows = data[: message.step * message.height].reshape(message.height, message.step)[:, : message.width * item]
        order = ">" if message.is_bigendian else "<"
        element = np.dtype(dtype)
        image = np.ascontiguousarray(rows).view(element.newbyteorder(order) if element.itemsize > 1 else element)
        return image.reshape(message.height, message.width, channels).squeeze(-1) if channels == 1 else \
            image.reshape(message.height, message.width, channels)

    def _depth(self, message, index: int) -> np.ndarray:
        encoding = message.encoding.upper()
        if encoding in ("16UC1", "MONO16"):
            return self._pixels(message, np.uint16, 1, index).astype(np.uint16)
        require(encoding == "32FC1", f"depth encoding {message.encoding!r} is not supported (16UC1, mono16, 32FC1)",
                self.source, index)
        metres = np.nan_to_num(self._pixels(message, np.float32, 1, index).astype(np.float32), nan=0.0, posinf=0.0)
        return np.clip(np.rint(metres / DEPTH_SCALE_M), 0, np.iinfo(np.uint16).max).astype(np.uint16)

    def _registration(self, reader, depth_msg, color_msg, shape: tuple[int, int], index: int) -> tuple:
        """What `register_depth` needs for a depth topic in its own camera: its CameraInfo and the TF between the two.

        The depth camera's intrinsics come from the `CameraInfo` beside the depth topic (or
        `--topic depth_info=...`), the depth → colour transform from `/tf_static` and `/tf`.
        """
        infos = sorted(t for t, m in self._types.items() if m in INFO_TYPES)
        topic = self.topics.get("depth_info")
        if topic is None:
            namespace = _without_compressed(self.topics["depth"]).rsplit("/", 1)[0]
            beside = [t for t in infos if t.rsplit("/", 1)[0] == namespace]
            require(bool(beside), f"depth on {self.topics['depth']!r} is {shape[1]}x{shape[0]} in frame "
                    f"{depth_msg.header.frame_id!r}, not registered to colour, and no CameraInfo lies beside it "
                    f"(camera-info topics: {infos}); name one with --topic depth_info=TOPIC, or use an aligned depth topic",
                    self.source, index)
            topic = beside[0]
        depth_camera = self._camera_model(self._first_message(reader, topic), topic).intrinsics()
        require(depth_camera.shape == shape, f"CameraInfo {topic!r} is {depth_camera.width}x{depth_camera.height} but the "
                f"depth images are {shape[1]}x{shape[0]}", self.source, index)
        T = self._transform(reader, depth_msg.header.frame_id, color_msg.header.frame_id, index)
        return depth_camera, self.calibration().camera.intrinsics(), T, DEPTH_SCALE_M

    def _first_message(self, reader, topic: str):
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, _, raw in reader.messages(connections=connections):
            return reader.deserialize(raw, connection.msgtype)
        raise CaptureError(f"missing calibration: camera-info topic {topic!r} holds no message", path=self.source)

    def _transform(self, reader, source_frame: str, target_frame: str, index: int) -> np.ndarray:
        """4x4 mapping `source_frame` points into `target_frame`, composed from the bag's TF messages."""
        from scipy.spatial.transform import Rotation

        edges: dict[str, dict[str, np.ndarray]] = {}
        connections = [c for c in reader.connections if c.msgtype in TF_TYPES]
        for connection, _, raw in reader.messages(connections=connections):
            for item in reader.deserialize(raw, connection.msgtype).transforms:
                t, q = item.transform.translation, item.transform.rotation
                T = np.eye(4)
                T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                T[:3, 3] = [t.x, t.y, t.z]
                parent, child = item.header.frame_id.lstrip("/"), item.child_frame_id.lstrip("/")
                edges.setdefault(parent, {}).setdefault(child, T)  # T_parent_child
                edges.setdefault(child, {}).setdefault(parent, np.linalg.inv(T))
        start, goal = source_frame.lstrip("/"), target_frame.lstrip("/")
        paths = {goal: np.eye(4)}  # frame -> T_goal_frame, grown outwards from the goal
        frontier = [goal]
        while frontier and start not in paths:
            frame = frontier.pop(0)
            for neighbour, T_frame_neighbour in edges.get(frame, {}).items():
                if neighbour not in paths:
                    paths[neighbour] = paths[frame] @ T_frame_neighbour
                    frontier.append(neighbour)
        require(start in paths, f"no TF path from the depth frame {source_frame!r} to the colour frame {target_frame!r} "
                f"in the bag's /tf and /tf_static (frames: {sorted(edges)})", self.source, index)
        return paths[start]

    def frames(self) -> Iterator[Frame]:
        calibration = self.calibration()
        size = (calibration.camera.height, calibration.camera.width)
        pairer = StreamPairer(self.tolerance)
        first: float | None = None
        stamps: list[float] = []  # one float a frame, for the frame rate
        registration = None  # (depth camera, colour camera, T_color_depth, scale) once depth proves unregistered
        count = 0
        try:
            with self._reader_cls([self.source]) as reader:
                connections = [c for c in reader.connections if c.topic in (self.topics["color"], self.topics["depth"])]
                for connection, _, raw in reader.messages(connections=connections):
                    message = reader.deserialize(raw, connection.msgtype)
                    kind = "color" if connection.topic == self.topics["color"] else "depth"
                    pair = pairer.push(kind, _stamp(message), (message, connection.msgtype))
                    if pair is None:
                        continue
                    stamp, (color_msg, color_type), (depth_msg, _) = pair
                    color, jpeg = self._color(color_msg, color_type, count)
                    depth = self._depth(depth_msg, count)
                    if depth.shape != size or depth_msg.header.frame_id != color_msg.header.frame_id:
                        if registration is None:
                            registration = self._registration(reader, depth_msg, color_msg, depth.shape, count)
                            calibration.extra["depth_registered_by"] = "ved-data (depth CameraInfo + TF)"
                        depth = register_depth(depth, *registration)
                    first = stamp if first is None else first
                    stamps.append(stamp)
                    yield Frame(timestamp=stamp - first, depth=depth, color=color, color_jpeg=jpeg)
                    count += 1
        except CaptureError:
            raise
        except Exception as error:  # noqa: BLE001 - rosbags/sqlite/lz4 errors of a damaged bag
            raise CaptureError(f"bag cannot be read past frame {count} ({type(error).__name__}: {error})",
                               path=self.source, frame=count) from None
        if first is not None:
            calibration.extra["start_time_unix"] = first
        if len(stamps) > 1:
            calibration.fps = round(1.0 / float(np.median(np.diff(stamps))), 3)
        unpaired = pairer.finish()
        if any(unpaired.values()):
            logger.warning("%s: %d colour and %d depth message(s) had no partner within %.0f ms and were dropped",
                           self.source, unpaired["color"], unpaired["depth"], self.tolerance * 1000)


def write_bag(reader, path: Path, ros: int = 2, color_topic: str = "/camera/color/image_raw",
              depth_topic: str = "/camera/aligned_depth_to_color/image_raw",
              info_topic: str | None = "/camera/color/camera_info", jpeg_color: bool = False) -> int:
    """Write any reader's frames as a ROS 2 bag folder or a ROS 1 `.bag` (`ros`), with rosbags' own writers.

    rgb8 colour (or, with `jpeg_color`, a JPEG `CompressedImage`: a reader's JPEG bytes as they
    are, others encoded), 16UC1 depth and CameraInfo per frame. For exporting a capture to ROS tools, and
    for the round-trip tests (`info_topic=None` writes no CameraInfo: a bag without calibration).
    Returns the frame count.
    """
    from rosbags.typesys import Stores, get_typestore

    if ros == 2:
        from rosbags.rosbag2 import Writer

        store = get_typestore(Stores.ROS2_HUMBLE)
        open_writer, serialize = (lambda: Writer(Path(path), version=9)), store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        open_writer, serialize = (lambda: Writer(Path(path))), store.serialize_ros1
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Image, Info = types["sensor_msgs/msg/Image"], types["sensor_msgs/msg/CameraInfo"]
    Compressed = types["sensor_msgs/msg/CompressedImage"]
    RoI = types["sensor_msgs/msg/RegionOfInterest"]
    cam = reader.calibration().camera
    coeffs = list(cam.distortion.coeffs) if cam.distortion else [0.0] * 5
    lens = {  # CameraInfo's matrices; ROS 1 spells them in capitals
        "d": np.asarray(coeffs, dtype=np.float64),
        "k": np.asarray([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], dtype=np.float64),
        "r": np.eye(3).reshape(-1),
        "p": np.asarray([cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], dtype=np.float64),
    }
    lens = lens if ros == 2 else {key.upper(): value for key, value in lens.items()}
    count = 0
    with open_writer() as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=store)
                       for topic, msgtype in ((color_topic, (Compressed if jpeg_color else Image).__msgtype__),
                                              (depth_topic, Image.__msgtype__),
                                              (info_topic, Info.__msgtype__)) if topic is not None}
        for frame in reader.frames():
            nanos = int(round(frame.timestamp * 1e9))
            stamp = Time(sec=nanos // 10**9, nanosec=nanos % 10**9)
            fields = {"stamp": stamp, "frame_id": "camera_color_optical_frame"} | ({"seq": count} if ros == 1 else {})
            header = Header(**fields)
            rgb = np.ascontiguousarray(frame.rgb())
            depth = np.ascontiguousarray(frame.depth.astype("<u2"))
            if jpeg_color:
                jpeg = frame.color_jpeg or cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
                color = Compressed(header=header, format="jpeg", data=np.frombuffer(jpeg, dtype=np.uint8))
            else:
                color = Image(header=header, height=cam.height, width=cam.width, encoding="rgb8", is_bigendian=0,
                              step=cam.width * 3, data=rgb.reshape(-1).view(np.uint8))
            messages = (
                (color_topic, color),
                (depth_topic, Image(header=header, height=cam.height, width=cam.width, encoding="16UC1", is_bigendian=0,
                                    step=cam.width * 2, data=depth.reshape(-1).view(np.uint8))),
                (info_topic, Info(header=header, height=cam.height, width=cam.width,
                                  distortion_model="rational_polynomial" if len(coeffs) > 5 else "plumb_bob",
                                  binning_x=0, binning_y=0, roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                                  **lens)),
            )
            for topic, message in messages:
                if topic is not None:
                    writer.write(connections[topic], nanos, serialize(message, message.__msgtype__))
            count += 1
    return count
