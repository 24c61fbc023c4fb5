"""`ved-data bench readers`: how well and how fast the capture readers work.

- Registration on the real Azure Kinect recording (`tests/data/azure_kinect_mug/`): the distance
  from each depth discontinuity of the registered depth to the nearest colour edge, against the
  same depth moved without the depth → colour extrinsics, and the time per frame.
- Conversion of the example episode through each writable format (ROS 2, ROS 1, RealSense, RISE)
  and back into the raw layout: frames per second, and the peak of memory allocated meanwhile
  against the size of the recording's frames (streaming: the peak stays at a few frames).
"""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
KINECT_RECORDING = REPO_ROOT / "tests" / "data" / "azure_kinect_mug" / "recording.mkv"
EXAMPLE_EPISODE = REPO_ROOT / "examples" / "raw" / "episode_000"
DEPTH_EDGE_STEP_MM = 50  # neighbouring depth readings further apart than this are an edge
CANNY_THRESHOLDS = (30, 90)
NEAR_EDGE_PX = 2.0


def edge_offsets(depth: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """Distance (px) from each depth discontinuity (> 5 cm between neighbours) to the nearest colour edge."""
    z = depth.astype(np.float32)
    valid = z > 0
    jump = np.zeros_like(valid)
    step_x = (np.abs(np.diff(z, axis=1)) > DEPTH_EDGE_STEP_MM) & valid[:, 1:] & valid[:, :-1]
    step_y = (np.abs(np.diff(z, axis=0)) > DEPTH_EDGE_STEP_MM) & valid[1:] & valid[:-1]
    jump[:, 1:] |= step_x
    jump[:, :-1] |= step_x
    jump[1:] |= step_y
    jump[:-1] |= step_y
    gray = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (5, 5), 0)
    edges = cv2.Canny(gray, *CANNY_THRESHOLDS)
    distance = cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 5)
    return distance[jump]


def raw_kinect_depth(reader) -> np.ndarray:
    """The recording's first depth frame as stored (depth camera frame, big-endian millimetres)."""
    import av

    with av.open(str(reader.source)) as container:
        track = next(s for s in container.streams.video if s.metadata.get("title") == "DEPTH")
        packet = next(p for p in container.demux(track) if p.size)
    shape = (reader.depth_intrinsics.height, reader.depth_intrinsics.width)
    return np.frombuffer(bytes(packet), ">u2").reshape(shape).astype(np.uint16)


def bench_registration(repeats: int = 5) -> dict[str, Any]:
    from ved_data.geometry.registration import register_depth
    from ved_data.readers.azure_kinect import DEPTH_SCALE_M, AzureKinectReader

    reader = AzureKinectReader(KINECT_RECORDING)
    frame = next(iter(reader.frames()))
    rgb, raw = frame.rgb(), raw_kinect_depth(reader)
    started = time.perf_counter()
    for _ in range(repeats):
        registered = register_depth(raw, reader.depth_intrinsics, reader.color_intrinsics, reader.T_color_depth,
                                    DEPTH_SCALE_M, reader.depth_valid)
    seconds = (time.perf_counter() - started) / repeats
    unmoved = register_depth(raw, reader.depth_intrinsics, reader.color_intrinsics, np.eye(4), DEPTH_SCALE_M,
                             reader.depth_valid)
    ours, without = edge_offsets(registered, rgb), edge_offsets(unmoved, rgb)
    return {
        "kinect_edge_offset_median_px": float(np.median(ours)),
        "kinect_edge_share_within_2px": float(np.mean(ours <= NEAR_EDGE_PX)),
        "kinect_no_extrinsics_edge_offset_median_px": float(np.median(without)),
        "kinect_no_extrinsics_share_within_2px": float(np.mean(without <= NEAR_EDGE_PX)),
        "kinect_registered_coverage": float(np.mean(registered > 0)),
        "kinect_register_ms_per_frame": seconds * 1000,
    }


def _measured_conversion(reader, folder: Path) -> tuple[int, float, int]:
    from ved_data.readers.convert import write_episode

    tracemalloc.start()
    try:
        started = time.perf_counter()
        frames = write_episode(reader, folder)
        seconds = time.perf_counter() - started
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return frames, seconds, peak


def bench_conversion() -> dict[str, Any]:
    from ved_data.readers.folder import FolderReader
    from ved_data.readers.realsense import RealSenseReader, write_recording
    from ved_data.readers.rise import RiseReader, sources as rise_sources, write_episode as write_rise
    from ved_data.readers.rosbag import RosBagReader, write_bag

    source = FolderReader(EXAMPLE_EPISODE)
    camera = source.calibration().camera
    frame_bytes = camera.width * camera.height * (3 + 2)
    figures: dict[str, Any] = {"example_frames": source.episode.num_frames}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_bag(source, root / "ros2")
        write_bag(source, root / "ros1.bag", ros=1)
        write_recording(source, root / "realsense.db3")
        write_rise(source, root / "rise", "episode", "000000000000")
        readers = {
            "ros2": RosBagReader(root / "ros2"),
            "ros1": RosBagReader(root / "ros1.bag"),
            "realsense": RealSenseReader(root / "realsense.db3"),
            "rise": RiseReader(rise_sources(root / "rise")[0]),
            "folder": source,
        }
        for name, reader in readers.items():
            frames, seconds, peak = _measured_conversion(reader, root / "out" / name)
            figures[f"{name}_convert_fps"] = frames / seconds
            figures[f"{name}_peak_frames_held"] = peak / frame_bytes
    figures["recording_frames_bytes"] = source.episode.num_frames * frame_bytes
    return figures


def bench_readers() -> dict[str, Any]:
    return bench_registration() | bench_conversion()
