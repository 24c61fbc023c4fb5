"""Capture readers on real or SDK-written files: Azure Kinect (the real recording), ROS 2 (rosbags'
own writer), RealSense (the SDK's own recorder), their errors, detection and streaming."""

from __future__ import annotations

import itertools
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLE_RAW, TEST_DATA
from ved_data.bench.readers import edge_offsets, raw_kinect_depth
from ved_data.capture import CameraModel, open_episode, validate_frames
from ved_data.errors import CaptureError
from ved_data.geometry.registration import register_depth
from ved_data.readers import FORMATS, detect_format, resolve_format
from ved_data.readers.azure_kinect import AzureKinectReader, read_attachment
from ved_data.readers.base import StreamPairer
from ved_data.readers.convert import convert_input, write_episode
from ved_data.readers.folder import FolderReader
from ved_data.readers.realsense import RealSenseReader, write_recording
from ved_data.readers.rosbag import RosBagReader, write_bag

KINECT = TEST_DATA / "azure_kinect_mug"
EXAMPLE_EPISODE = EXAMPLE_RAW / "episode_000"
ROUND_TRIP_FRAMES = 4


class FirstFrames:
    """The first `n` frames of a reader (keeps the written test files small)."""

    def __init__(self, reader, n: int):
        self.reader, self.n = reader, n
        self.source, self.name = reader.source, reader.name

    def calibration(self):
        return self.reader.calibration()

    def frames(self):
        return itertools.islice(self.reader.frames(), self.n)


def example(n: int = ROUND_TRIP_FRAMES) -> FirstFrames:
    return FirstFrames(FolderReader(EXAMPLE_EPISODE), n)


def assert_same_frames(expected, actual) -> None:
    want, got = list(expected.frames()), list(actual.frames())
    assert len(got) == len(want)
    for index, (a, b) in enumerate(zip(want, got)):
        assert np.array_equal(a.rgb(), b.rgb()), f"colour of frame {index} differs"
        assert np.array_equal(a.depth, b.depth), f"depth of frame {index} differs"
        assert b.timestamp == pytest.approx(a.timestamp, abs=1e-6)
    assert actual.calibration().camera == expected.calibration().camera
    assert actual.calibration().depth_scale == expected.calibration().depth_scale


# --- Azure Kinect: the real recording --------------------------------------------------------------------


@pytest.fixture(scope="module")
def kinect() -> AzureKinectReader:
    return AzureKinectReader(KINECT / "recording.mkv")


@pytest.fixture(scope="module")
def kinect_frame(kinect):
    frames = list(kinect.frames())
    assert len(frames) == 1  # the recording holds one capture
    return frames[0]


def test_kinect_calibration_is_the_attachment_and_its_intrinsics_follow_calibration_json(kinect) -> None:
    calibration = json.loads((KINECT / "calibration.json").read_text())
    assert read_attachment(KINECT / "recording.mkv") == calibration
    color = next(c for c in calibration["CalibrationInformation"]["Cameras"] if c["Purpose"].endswith("PhotoVideo"))
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _, _, p2, p1 = color["Intrinsics"]["ModelParameters"]
    # 720p: the 4096x3072 sensor scaled to 1280x960, 120 rows cropped top and bottom, pixel centres at integers.
    camera = kinect.calibration().camera
    assert (camera.width, camera.height) == (1280, 720)
    assert camera.fx == pytest.approx(fx * 1280) and camera.fy == pytest.approx(fy * 960)
    assert camera.cx == pytest.approx(cx * 1280 - 0.5) and camera.cy == pytest.approx(cy * 960 - 120 - 0.5)
    assert camera.distortion.coeffs == pytest.approx([k1, k2, p1, p2, k3, k4, k5, k6])
    assert kinect.depth_intrinsics.fx == pytest.approx(504.6, abs=0.1)  # SOURCE.txt's derived value


def test_kinect_registered_depth_edges_line_up_with_colour_edges(kinect, kinect_frame) -> None:
    rgb = kinect_frame.rgb()
    assert kinect_frame.depth.shape == rgb.shape[:2] == (720, 1280)
    registered = edge_offsets(kinect_frame.depth, rgb)
    # The same depth moved without the depth -> colour extrinsics (only the lens models applied).
    raw = raw_kinect_depth(kinect)
    assert np.median(raw[raw > 0]) == 1491  # SOURCE.txt: millimetres, median 1491
    unmoved = edge_offsets(register_depth(raw, kinect.depth_intrinsics, kinect.color_intrinsics, np.eye(4), 0.001,
                                           kinect.depth_valid), rgb)
    # Measured: median 1.0 px, 71 % within 2 px; without extrinsics 15 px, 9 %.
    assert np.median(registered) <= 1.5
    assert np.mean(registered <= 2) >= 0.6
    assert np.median(unmoved) >= 5 * max(np.median(registered), 1.0)


def test_kinect_converts_to_a_valid_episode_with_the_cameras_own_jpeg(tmp_path: Path, kinect, kinect_frame) -> None:
    write_episode(kinect, tmp_path / "mug")
    episode = open_episode(tmp_path / "mug")
    validate_frames(episode)
    assert episode.color_paths[0].read_bytes() == kinect_frame.color_jpeg
    assert np.array_equal(episode.read_depth_m(0), kinect_frame.depth * np.float32(0.001))
    assert episode.meta.model_extra["device_serial"] == "001514394512"
    assert episode.meta.depth_frame_offset == 0  # paired by timestamp in the reader: ingest estimates no offset


def _copy_without_attachment(tmp_path: Path) -> Path:
    target = tmp_path / "noattach" / "recording.mkv"
    target.parent.mkdir()
    subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-i", str(KINECT / "recording.mkv"), "-map", "0:0", "-map", "0:1",
                    "-c", "copy", "-allow_raw_vfw", "1", str(target)], check=True, timeout=60)
    return target


def test_kinect_missing_calibration_is_one_clear_error_and_calibration_json_beside_it_is_used(tmp_path: Path) -> None:
    recording = _copy_without_attachment(tmp_path)
    with pytest.raises(CaptureError, match="missing calibration.*no calibration.json attachment") as error:
        AzureKinectReader(recording)
    assert str(recording) in str(error.value)
    shutil.copy(KINECT / "calibration.json", recording.parent)
    assert AzureKinectReader(recording).calibration().camera.fx == pytest.approx(611.795, abs=1e-3)


@pytest.mark.parametrize("keep", [0.3, 0.75])  # cut inside the depth frame, inside the IR frame after it
def test_kinect_truncated_recording_fails_with_no_partial_episode(tmp_path: Path, keep: float) -> None:
    data = (KINECT / "recording.mkv").read_bytes()
    cut = tmp_path / "in" / "cut.mkv"
    cut.parent.mkdir()
    cut.write_bytes(data[: int(len(data) * keep)])
    report = convert_input(cut.parent, tmp_path / "out")
    assert report.folders == [] and len(report.failures) == 1
    assert "cut.mkv" in report.failures[0][1] and "truncated" in report.failures[0][1]
    assert list((tmp_path / "out").iterdir()) == []


# --- ROS 2: bags written with rosbags' own writer ------------------------------------------------------


@pytest.fixture(scope="module")
def ros2_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ros2") / "example_bag"
    assert write_bag(example(), path) == ROUND_TRIP_FRAMES
    return path


def test_ros2_round_trip_gives_identical_frames_intrinsics_and_timestamps(ros2_bag: Path, tmp_path: Path) -> None:
    assert detect_format(ros2_bag) == "ros2"
    reader = RosBagReader(ros2_bag)
    assert reader.topics == {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                             "info": "/camera/color/camera_info"}
    assert_same_frames(example(), reader)
    assert reader.calibration().fps == example().calibration().fps  # from the stamps: a bag declares no rate
    write_episode(reader, tmp_path / "back")  # and into the raw layout: the example's own frames again
    assert_same_frames(example(), FolderReader(tmp_path / "back"))


def test_ros2_jpeg_colour_is_passed_through_as_the_bag_holds_it(kinect, kinect_frame, tmp_path: Path) -> None:
    write_bag(kinect, tmp_path / "kinect_bag", jpeg_color=True)
    reader = RosBagReader(tmp_path / "kinect_bag")
    assert reader.calibration().camera == kinect.calibration().camera  # rational distortion through CameraInfo
    [frame] = list(reader.frames())
    assert frame.color_jpeg == kinect_frame.color_jpeg and np.array_equal(frame.depth, kinect_frame.depth)


def _write_unregistered_bag(path: Path, with_tf: bool = True) -> None:
    """Colour from the example and depth from a second, half-resolution camera 5 cm to its right
    (a 0.8 m plane), with both CameraInfos and the depth -> colour pose in /tf_static: a raw bag
    recorded without `align_depth`."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    colour = example(2)
    cam = colour.calibration().camera

    def info(header, width, height, fx, cx, cy):
        return t["sensor_msgs/msg/CameraInfo"](
            header=header, height=height, width=width, distortion_model="plumb_bob", d=np.zeros(5),
            k=np.array([fx, 0, cx, 0, fx, cy, 0, 0, 1.0]), r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    with Writer(path, version=9) as writer:
        topics = {"/camera/color/image_raw": "sensor_msgs/msg/Image", "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
                  "/camera/depth/image_rect_raw": "sensor_msgs/msg/Image", "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
                  "/tf_static": "tf2_msgs/msg/TFMessage"}
        connections = {topic: writer.add_connection(topic, kind, typestore=store) for topic, kind in topics.items()}

        def write(topic, nanos, message):
            writer.write(connections[topic], nanos, store.serialize_cdr(message, message.__msgtype__))

        if with_tf:
            pose = t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                frame_id="camera_color_optical_frame"),
                child_frame_id="camera_depth_optical_frame",
                transform=t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](x=0.05, y=0.0, z=0.0),
                                                            rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            write("/tf_static", 0, t["tf2_msgs/msg/TFMessage"](transforms=[pose]))
        for index, frame in enumerate(colour.frames()):
            nanos = int(round(frame.timestamp * 1e9)) + 1
            stamp = t["builtin_interfaces/msg/Time"](sec=nanos // 10**9, nanosec=nanos % 10**9)
            color_header = t["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_color_optical_frame")
            depth_header = t["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_depth_optical_frame")
            rgb = np.ascontiguousarray(frame.rgb())
            depth = np.full((cam.height // 2, cam.width // 2), 800, dtype="<u2")
            write("/camera/color/image_raw", nanos, t["sensor_msgs/msg/Image"](
                header=color_header, height=cam.height, width=cam.width, encoding="rgb8", is_bigendian=0, step=cam.width * 3,
                data=rgb.reshape(-1)))
            write("/camera/color/camera_info", nanos, info(color_header, cam.width, cam.height, cam.fx, cam.cx, cam.cy))
            write("/camera/depth/image_rect_raw", nanos, t["sensor_msgs/msg/Image"](
                header=depth_header, height=depth.shape[0], width=depth.shape[1], encoding="16UC1", is_bigendian=0,
                step=depth.shape[1] * 2, data=depth.reshape(-1).view(np.uint8)))
            write("/camera/depth/camera_info", nanos, info(depth_header, depth.shape[1], depth.shape[0], cam.fx / 2,
                                                           (cam.cx + 0.5) / 2 - 0.5, (cam.cy + 0.5) / 2 - 0.5))


def test_ros_depth_in_its_own_camera_is_registered_with_its_camera_info_and_tf(tmp_path: Path) -> None:
    _write_unregistered_bag(tmp_path / "raw_bag")
    reader = RosBagReader(tmp_path / "raw_bag")
    assert reader.topics["depth"] == "/camera/depth/image_rect_raw"
    frames = list(reader.frames())
    assert len(frames) == 2 and reader.calibration().extra["depth_registered_by"].startswith("ved-data")
    depth = frames[0].depth
    fx = example().calibration().camera.fx
    shift = fx * 0.05 / 0.8  # 37.5 px: the depth camera sits 5 cm right of colour, the plane 0.8 m away
    assert depth.shape == (480, 640)
    assert not depth[:, : int(shift) - 2].any()  # nothing seen there by the depth camera
    assert set(np.unique(depth[:, int(shift) + 2:])) == {800}
    _write_unregistered_bag(tmp_path / "no_tf", with_tf=False)
    with pytest.raises(CaptureError, match="no TF path from the depth frame 'camera_depth_optical_frame' to the colour frame"):
        list(RosBagReader(tmp_path / "no_tf").frames())


def test_ros1_bag_round_trip(tmp_path: Path) -> None:
    bag = tmp_path / "example.bag"
    write_bag(example(), bag, ros=1)
    assert detect_format(bag) == "ros1"
    reader = RosBagReader(bag)
    assert reader.calibration().extra["source_format"] == "ros1"
    assert_same_frames(example(), reader)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    with pytest.raises(CaptureError, match="cut.bag"):
        list(RosBagReader(cut).frames())


def test_ros2_topic_errors_name_the_bag_and_the_topics_it_has(ros2_bag: Path, tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match=r"topic '/nope' \(depth\) is not in the bag; its image topics are \[.*/camera/color/image_raw"):
        RosBagReader(ros2_bag, {"depth": "/nope"})
    stripped = tmp_path / "no_info"  # a bag without CameraInfo: the calibration is missing
    write_bag(example(1), stripped, info_topic=None)
    with pytest.raises(CaptureError, match="missing calibration: no CameraInfo topic beside the colour topic"):
        RosBagReader(stripped)


def test_ros_topic_detection_on_the_realsense_drivers_topics() -> None:
    from ved_data.readers.rosbag import choose_topics

    image, compressed, info = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
    types = {  # what `ros2 launch realsense2_camera rs_launch.py align_depth.enable:=true` publishes
        "/camera/color/image_raw": image, "/camera/color/image_raw/compressed": compressed,
        "/camera/color/camera_info": info, "/camera/depth/image_rect_raw": image, "/camera/depth/camera_info": info,
        "/camera/aligned_depth_to_color/image_raw": image, "/camera/aligned_depth_to_color/camera_info": info,
        "/camera/infra1/image_rect_raw": image, "/camera/infra1/camera_info": info,
    }
    assert choose_topics(types, {}, Path("bag")) == {"depth": "/camera/aligned_depth_to_color/image_raw",
                                                     "color": "/camera/color/image_raw", "info": "/camera/color/camera_info"}
    types["/camera2/color/image_raw"] = image  # a second camera: the colour topic is no longer unambiguous
    with pytest.raises(CaptureError, match=r"cannot tell the colour topic: candidates .*name it with --topic color=TOPIC"):
        choose_topics(types, {}, Path("bag"))
    assert choose_topics(types, {"color": "/camera2/color/image_raw", "info": "/camera/color/camera_info"},
                         Path("bag"))["color"] == "/camera2/color/image_raw"


def test_ros2_truncated_bag_fails_with_one_clear_error(ros2_bag: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut_bag"
    shutil.copytree(ros2_bag, cut)
    database = next(cut.glob("*.db3"))
    database.write_bytes(database.read_bytes()[: database.stat().st_size // 2])
    with pytest.raises(CaptureError) as error:
        list(RosBagReader(cut).frames())
    assert "cut_bag" in str(error.value)


# --- RealSense: files the SDK's own recorder writes ----------------------------------------------------


@pytest.fixture(scope="module")
def realsense_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("realsense") / "example.db3"  # pyrealsense2 2.59 records .db3 only
    assert write_recording(example(), path) == ROUND_TRIP_FRAMES
    return path


def test_realsense_round_trip_through_the_sdk_gives_identical_frames(realsense_file: Path) -> None:
    assert detect_format(realsense_file) == "realsense"
    reader = RealSenseReader(realsense_file)
    assert not reader.needs_align  # recorded registered: passed through, rs.align would re-splat it
    assert_same_frames(example(), reader)
    assert reader.calibration().extra["dropped_frames"] == {"color": 0, "depth": 0}


def test_realsense_reports_a_frame_missing_from_the_recording(tmp_path: Path) -> None:
    class WithoutFrame2(FirstFrames):
        def frames(self):
            return (frame for index, frame in enumerate(super().frames()) if index != 2)

    path = tmp_path / "gap.db3"
    write_recording(WithoutFrame2(FolderReader(EXAMPLE_EPISODE), 4), path)
    reader = RealSenseReader(path)
    assert len(list(reader.frames())) == 3
    assert reader.calibration().extra["dropped_frames"] == {"color": 1, "depth": 1}


SLOW_READER = """
import sys, time
import numpy as np
from pathlib import Path
from ved_data.capture import CameraModel
from ved_data.readers.base import Frame, StreamCalibration
from ved_data.readers.realsense import RealSenseReader, write_recording

class Synthetic:
    source, name = Path("synthetic"), "synthetic"
    def calibration(self):
        return StreamCalibration(CameraModel(width=64, height=48, fx=50, fy=50, cx=31.5, cy=23.5), 0.001, 30.0, {})
    def frames(self):
        for i in range(40):  # more than a sensor's frame pool (16)
            yield Frame(timestamp=i / 30, depth=np.full((48, 64), 500 + i, np.uint16), color=np.full((48, 64, 3), i, np.uint8))

path = Path(sys.argv[1])
write_recording(Synthetic(), path)
reader = RealSenseReader(path)
count = 0
for frame in reader.frames():
    assert frame.depth[0, 0] == 500 + count
    time.sleep(0.01)  # slower than the playback: it must wait for the reader, not drop or hang
    count += 1
print(count, reader.calibration().extra["dropped_frames"])
"""


def test_realsense_playback_waits_for_a_slow_reader(tmp_path: Path) -> None:
    import sys

    done = subprocess.run([sys.executable, "-c", SLOW_READER, str(tmp_path / "long.db3")], capture_output=True, text=True,
                          timeout=120)  # a separate process: a regression would hang, not fail
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[0] == "40 {'color': 0, 'depth': 0}"


def test_realsense_depth_in_another_geometry_is_aligned_by_the_sdk(tmp_path: Path) -> None:
    color = example(2).calibration().camera
    half = CameraModel(width=color.width // 2, height=color.height // 2, fx=color.fx / 2, fy=color.fy / 2,
                       cx=(color.cx + 0.5) / 2 - 0.5, cy=(color.cy + 0.5) / 2 - 0.5)
    plane_mm = 800
    path = tmp_path / "half_depth.db3"
    write_recording(example(2), path, depth_camera=half,
                    depth_of=lambda frame: np.full((half.height, half.width), plane_mm, np.uint16))
    reader = RealSenseReader(path)
    assert reader.needs_align
    frames = list(reader.frames())
    assert len(frames) == 2
    depth = frames[0].depth
    assert depth.shape == (color.height, color.width)
    assert np.mean(depth > 0) > 0.95 and set(np.unique(depth[depth > 0])) == {plane_mm}


def test_realsense_truncated_file_fails_with_one_clear_error(realsense_file: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.db3"
    cut.write_bytes(realsense_file.read_bytes()[: realsense_file.stat().st_size // 3])
    with pytest.raises(CaptureError) as error:
        list(RealSenseReader(cut).frames())
    assert "cut.db3" in str(error.value)


# --- shared pieces ----------------------------------------------------------------------------------------


def test_pairer_pairs_within_tolerance_drops_orphans_and_holds_only_the_skew() -> None:
    pairer = StreamPairer(tolerance=0.010)
    messages = []
    for i in range(200):
        t = i / 30
        if i != 50:
            messages.append(("color", t, f"c{i}"))
        if i != 120:
            messages.append(("depth", t + 0.004, f"d{i}"))  # depth 4 ms late
    pairs, longest_wait = [], 0
    for kind, stamp, payload in sorted(messages, key=lambda m: m[1]):
        pair = pairer.push(kind, stamp, payload)
        longest_wait = max(longest_wait, *(len(q) for q in pairer.waiting.values()))
        if pair is not None:
            pairs.append(pair)
    assert pairer.finish() == {"color": 1, "depth": 1}
    assert len(pairs) == 198 and all(c[1:] == d[1:] for _, c, d in pairs)
    assert longest_wait <= 2  # an orphan waits until the next message of its own stream passes it, never longer


def test_detection_and_format_errors(tmp_path: Path, ros2_bag: Path) -> None:
    assert detect_format(EXAMPLE_RAW) == "folder"
    assert detect_format(KINECT) == "azure-kinect"
    assert set(FORMATS) >= {"folder", "azure-kinect", "ros2", "ros1", "realsense"}
    with pytest.raises(CaptureError, match="no readable recordings found"):
        detect_format(tmp_path)
    with pytest.raises(CaptureError, match="unknown format 'kinect'"):
        resolve_format(tmp_path, "kinect")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(KINECT / "recording.mkv", mixed)
    shutil.copytree(ros2_bag, mixed / "bag")
    with pytest.raises(CaptureError, match=r"several formats \(azure-kinect, ros2\): choose one with --format"):
        detect_format(mixed)


# --- RISE / RH20T layout ---------------------------------------------------------------------------------


def test_rise_layout_round_trip_and_its_errors(tmp_path: Path) -> None:
    from ved_data.readers.rise import RiseReader, write_episode as write_rise

    task = tmp_path / "collect_cups"
    episode = write_rise(example(), task, "scene_0001", "750612070851")
    assert detect_format(task) == "rise"
    [source] = resolve_format(task, None).sources(task)
    reader = RiseReader(source)
    assert reader.name == "scene_0001"
    assert_same_frames(example(), reader)
    # RISE cuts an episode at its metadata's finish_time (milliseconds, like the frame names).
    stamps = sorted(int(p.stem) for p in (source / "color").iterdir())
    (episode / "metadata.json").write_text(json.dumps({"finish_time": stamps[1]}))
    assert len(list(RiseReader(source).frames())) == 2
    (source / "depth" / f"{stamps[0]}.png").unlink()
    with pytest.raises(CaptureError, match=f"depth frame {stamps[0]}.png is missing"):
        RiseReader(source)
    (episode / "timestamp.txt").write_text("42\n")
    with pytest.raises(CaptureError, match="missing calibration: .*42/intrinsics.npy does not exist"):
        RiseReader(source)


def test_vectorised_projection_equals_opencvs_for_the_kinect_lens(kinect) -> None:
    from ved_data.geometry.camera import project_points
    from ved_data.geometry.registration import project_with_distortion

    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-1, 1, (5000, 2)), rng.uniform(0.3, 3.0, 5000)])
    points[0, 2] = -1.0  # behind the camera: no projection
    for camera in (kinect.color_intrinsics, kinect.depth_intrinsics):
        ours, _ = project_with_distortion(points, camera)
        opencv, _ = project_points(points, camera)
        assert np.isnan(ours[0]).all()
        np.testing.assert_allclose(ours[1:], opencv[1:], atol=1e-6)


def test_rise_episode_with_another_camera_count_fails_alone(tmp_path: Path) -> None:
    from ved_data.readers.rise import write_episode as write_rise

    task = tmp_path / "task"
    for name in ("scene_1", "scene_2", "scene_3"):
        for serial in ("104122", "104123") if name != "scene_2" else ("104122",):
            write_rise(FirstFrames(FolderReader(EXAMPLE_EPISODE), 1), task, name, serial)
    report = convert_input(task, tmp_path / "raw")
    assert sorted(p.name for p in report.folders) == ["scene_1_cam_104122", "scene_1_cam_104123",
                                                       "scene_3_cam_104122", "scene_3_cam_104123"]
    [(name, reason)] = report.failures
    assert name == "scene_2" and "mismatched cameras: this episode has 1 camera(s) (cam_104122) but most" in reason


def test_conversion_streams_a_recording_instead_of_holding_it(tmp_path: Path) -> None:
    import tracemalloc

    source = FolderReader(EXAMPLE_EPISODE)
    write_bag(source, tmp_path / "bag")
    frame_bytes = 640 * 480 * (3 + 2)
    reader = RosBagReader(tmp_path / "bag")
    tracemalloc.start()
    try:
        frames = write_episode(reader, tmp_path / "raw" / "episode")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert frames == source.episode.num_frames == 36
    # Measured: 6.8 MB (4.4 frames' worth) for the 55 MB of frames in the recording.
    assert peak < 8 * frame_bytes < frames * frame_bytes / 4


def test_reconversion_follows_the_files_inside_a_bag_folder(ros2_bag: Path, tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    shutil.copytree(ros2_bag, bags / "take_1")
    first = convert_input(bags, tmp_path / "raw")
    again = convert_input(bags, tmp_path / "raw")
    assert first.converted == ["take_1"] and again.current == ["take_1"]
    database = next((bags / "take_1").glob("*.db3"))
    database.write_bytes(database.read_bytes()[: database.stat().st_size // 2])  # damaged in place
    damaged = convert_input(bags, tmp_path / "raw")
    assert [name for name, _ in damaged.failures] == ["take_1"]
    assert not (tmp_path / "raw" / "take_1").exists()  # its earlier conversion does not linger as an episode


def test_parallel_conversion_writes_the_same_bytes_and_fails_the_same_recording(ros2_bag: Path, tmp_path: Path) -> None:
    from conftest import tree_fingerprint

    bags = tmp_path / "bags"
    for name in ("a", "b"):
        shutil.copytree(ros2_bag, bags / name)
    (bags / "c").mkdir()
    (bags / "c" / "metadata.yaml").write_text("not: a bag\n")
    serial = convert_input(bags, tmp_path / "serial", jobs=1)
    parallel = convert_input(bags, tmp_path / "parallel", jobs=2)
    assert serial.converted == parallel.converted == ["a", "b"]
    assert [n for n, _ in serial.failures] == [n for n, _ in parallel.failures] == ["c"]

    def contents(root: Path) -> dict:
        return {path: digest for path, (_, _, digest) in tree_fingerprint(root).items() if not path.endswith(".source.json")}

    assert contents(tmp_path / "serial") == contents(tmp_path / "parallel")
