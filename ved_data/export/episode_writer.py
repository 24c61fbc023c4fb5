"""lerobot's dataset writer, with memory that does not grow with the episode and no PNG round trip.

lerobot's `DatasetWriter` (behind `LeRobotDataset.add_frame` / `save_episode`) is built for live
recording: it keeps every frame's values in a Python list until `save_episode`, writes each video
frame as a PNG to encode them afterwards, and converts the episode to Arrow through `datasets`
(`Dataset.from_dict`). For a ved-data export that means every frame's flattened cloud held in
memory until the episode ends, and most of the stage's time spent in PNG encoding and decoding and
in `datasets`' per-element conversion (profile in docs/throughput.md). `BoundedEpisodeWriter` is that same writer
(same files, metadata, statistics code, chunking rules, so lerobot reads, edits and trains on the
result unchanged) with these changes:

- the large columns (`SPILLED_KEYS`) go to a raw file per episode as each frame is added; the
  episode buffer keeps only their row numbers, and the data parquet is written from that file
  in row groups of `rows_per_group` frames, read one group at a time;
- Arrow columns are built straight from the numpy arrays (zero copy); `datasets` builds the
  same table (same schema and metadata) element by element;
- video frames go to lerobot's own streaming encoder (one PyAV thread per camera, lerobot's
  codec options and running statistics), which waits when its queue is full instead of dropping the
  frame (`BlockingVideoEncoder`);
- the clouds' statistics are lerobot's running statistics over the valid points, per channel
  (`ved_data.export.cloud_stats`), fed chunk by chunk from the spilled file.

It relies on lerobot's writer internals (pinned in uv.lock); tests/test_export.py reads the result
back with lerobot, trains on it and runs lerobot's dataset edits, so a change there fails loudly.
"""

from __future__ import annotations

import queue
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.artifacts import RawRows
from ved_data.export.cloud_stats import CLOUD_KEY, LABEL_KEY, CloudStats, cloud_stats_override

SPILLED_KEYS = (CLOUD_KEY, LABEL_KEY)
ROWS_PER_GROUP = 64  # frames per parquet row group: ~25 MB of 16k-point clouds in memory at a time
ENCODER_QUEUE_FRAMES = 8  # frames waiting for the video encoder (a 1280x720 frame is 2.8 MB)


# The classes below subclass lerobot's, so they are built on first use: importing lerobot imports
# torch, which every ved-data command would otherwise pay at start-up (the stages are imported then).
def _lerobot_writer_classes():
    from lerobot.datasets.dataset_writer import DatasetWriter
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    return DatasetWriter, StreamingVideoEncoder


def arrow_table(columns: dict[str, np.ndarray], hf_features: Any):
    """The Arrow table `datasets.Dataset.from_dict(columns, features=hf_features)` holds, built from
    the numpy arrays directly (fixed-size lists wrap the flat values without copying them)."""
    import datasets
    import pyarrow as pa

    arrays = []
    for key, feature in hf_features.items():
        values = np.asarray(columns[key])
        if isinstance(feature, datasets.Value):
            arrays.append(pa.array(values.reshape(len(values)), type=feature.pa_type))
        elif isinstance(feature, datasets.List) and feature.length > 0 and isinstance(feature.feature, datasets.Value):
            flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=feature.feature.pa_type)
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, feature.length))
        else:  # images, nested arrays, language columns: let `datasets` encode them
            table = datasets.Dataset.from_dict(columns, features=hf_features, split="train").with_format("arrow")[:]
            return table
    return pa.Table.from_arrays(arrays, schema=hf_features.arrow_schema)


class _Spill:
    """One episode's spilled columns: a raw file per key, one fixed-size row per frame."""

    def __init__(self, root: Path, features: dict[str, dict]):
        self.folder = Path(tempfile.mkdtemp(dir=root, prefix=".spill-"))
        self.specs = {key: (np.dtype(features[key]["dtype"]), tuple(features[key]["shape"])) for key in SPILLED_KEYS}
        self.files = {key: open(self.folder / f"{key}.bin", "wb") for key in SPILLED_KEYS}
        self.rows = 0

    def append(self, values: dict[str, np.ndarray]) -> int:
        for key, file in self.files.items():
            dtype, shape = self.specs[key]
            file.write(np.ascontiguousarray(values[key], dtype=dtype).reshape(shape).tobytes())
        self.rows += 1
        return self.rows - 1

    def arrays(self) -> dict[str, RawRows]:
        """Every spilled column as (rows, *shape), read a slice at a time with plain file reads (a
        memory map's pages would stay resident: RSS would grow with the episode again)."""
        for file in self.files.values():
            file.flush()
        return {key: RawRows(self.folder / f"{key}.bin", dtype.str, self.rows, shape) for key, (dtype, shape) in self.specs.items()}

    def remove(self) -> None:
        for file in self.files.values():
            file.close()
        shutil.rmtree(self.folder, ignore_errors=True)


def _blocking_video_encoder_class():
    _, StreamingVideoEncoder = _lerobot_writer_classes()

    class BlockingVideoEncoder(StreamingVideoEncoder):
        """lerobot's streaming encoder whose `feed_frame` waits for room in the queue.

        lerobot's version drops a frame when its encoder falls behind (right for a live robot, which
        must not stall); an offline export must never lose one, and a finished episode without
        statistics for a camera means its encoder failed. The statistics' `count` is the number of
        frames, as lerobot's PNG-based path reports it (its streaming path counts pixels), so
        episodes and datasets written either way aggregate alike.
        """

        def start_episode(self, *args: Any, **kwargs: Any) -> None:
            super().start_episode(*args, **kwargs)
            self._frames_fed = {key: 0 for key in self._frame_queues}
            self._first_frames: dict[str, np.ndarray] = {}

        def feed_frame(self, video_key: str, image: np.ndarray) -> None:
            if not self._episode_active:
                raise RuntimeError("No active episode. Call start_episode() first.")
            thread, frames = self._threads[video_key], self._frame_queues[video_key]
            item = np.array(image, copy=True)
            while True:
                if not thread.is_alive():
                    super().feed_frame(video_key, image)  # raises lerobot's message (the thread's error)
                    raise RuntimeError(f"encoder thread for {video_key} stopped")
                try:
                    frames.put(item, timeout=0.5)
                    if self._frames_fed[video_key] == 0:
                        self._first_frames[video_key] = item
                    self._frames_fed[video_key] += 1
                    return
                except queue.Full:
                    continue

        def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
            results = super().finish_episode()
            for key, (path, stats) in list(results.items()):
                if stats is None and self._frames_fed.get(key) == 1:  # lerobot's encoder needs two frames for stats
                    stats = _single_frame_stats(self._first_frames[key])
                    results[key] = (path, stats)
                if stats is None:
                    raise RuntimeError(f"video encoding gave no result for {key}")
                stats["count"] = np.array([self._frames_fed[key]])
            self._first_frames = {}
            return results

    return BlockingVideoEncoder


def _single_frame_stats(frame: np.ndarray) -> dict[str, np.ndarray]:
    """lerobot's per-channel image statistics of one (H, W, C) frame, before lerobot scales them."""
    from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats

    small = auto_downsample_height_width(np.asarray(frame).transpose(2, 0, 1))
    return get_feature_stats(small.transpose(1, 2, 0).reshape(-1, small.shape[0]), axis=0, keepdims=False)


def _bounded_writer_class():
    DatasetWriter, _ = _lerobot_writer_classes()

    class BoundedEpisodeWriter(DatasetWriter):
        """`DatasetWriter` with the large columns spilled to disk and written in row groups (module docstring)."""

        def __init__(self, *args: Any, rows_per_group: int = ROWS_PER_GROUP, **kwargs: Any):
            super().__init__(*args, **kwargs)
            self._rows_per_group = int(rows_per_group)
            self._spill: _Spill | None = None
            self._spilled: dict[str, RawRows] | None = None

        def add_frame(self, frame: dict) -> None:
            values = {key: frame[key] for key in SPILLED_KEYS}
            super().add_frame(frame)  # validates every feature, feeds the video encoder
            if self._spill is None:
                self._spill = _Spill(self._root, self._meta.features)
            row = self._spill.append(values)
            for key in SPILLED_KEYS:
                self.episode_buffer[key][-1] = np.int64(row)  # the value lives in the spill file

        def save_episode(self, episode_data: dict | None = None, parallel_encoding: bool = True) -> None:
            if episode_data is not None:
                raise ValueError("BoundedEpisodeWriter saves the episode built by add_frame only")
            if self._spill is None:
                return super().save_episode()  # lerobot's own error for an empty episode
            spilled = self._spill.arrays()
            stats = CloudStats()
            for start in range(0, self._spill.rows, self._rows_per_group):
                stop = min(start + self._rows_per_group, self._spill.rows)
                stats.update(spilled[CLOUD_KEY][start:stop], spilled[LABEL_KEY][start:stop])
            self._spilled = spilled
            cloud_stats = stats.result()
            try:
                # The buffer's cloud columns hold row numbers: their statistics are the ones gathered above.
                with cloud_stats_override(lambda _episode: cloud_stats):
                    super().save_episode()
            finally:
                self._spilled = None
                del spilled
                self._spill.remove()
                self._spill = None

        def clear_episode_buffer(self, delete_images: bool = True) -> None:
            if self._spill is not None:
                self._spill.remove()
                self._spill = None
            super().clear_episode_buffer(delete_images)

        def _save_episode_data(self, episode_buffer: dict) -> dict:
            """lerobot's `_save_episode_data` (same file placement rule), writing row groups from the spill."""
            import pyarrow.parquet as pq
            from lerobot.datasets.feature_utils import get_hf_features_from_features
            from lerobot.datasets.io_utils import get_file_size_in_mb
            from lerobot.datasets.utils import update_chunk_file_indices

            hf_features = get_hf_features_from_features(self._meta.features)
            if any(ft["dtype"] == "image" for ft in self._meta.features.values()):
                raise ValueError("BoundedEpisodeWriter writes video features only (image features need embedding)")
            num_frames = len(episode_buffer["index"])
            if self._latest_episode is None:
                chunk_idx, file_idx = 0, 0
                global_frame_index = 0
                self._current_file_start_frame = 0
                if self._meta.episodes is not None and len(self._meta.episodes) > 0:
                    latest_ep = self._meta.episodes[-1]
                    global_frame_index = latest_ep["dataset_to_index"]
                    chunk_idx, file_idx = update_chunk_file_indices(
                        latest_ep["data/chunk_index"], latest_ep["data/file_index"], self._meta.chunks_size
                    )
                    self._current_file_start_frame = global_frame_index
            else:
                latest_ep = self._latest_episode
                chunk_idx, file_idx = latest_ep["data/chunk_index"], latest_ep["data/file_index"]
                global_frame_index = latest_ep["index"][-1] + 1
                latest_path = self._root / self._meta.data_path.format(chunk_index=chunk_idx, file_index=file_idx)
                latest_size_in_mb = get_file_size_in_mb(latest_path)
                frames_in_current_file = global_frame_index - self._current_file_start_frame
                per_frame_mb = latest_size_in_mb / frames_in_current_file if frames_in_current_file > 0 else 0
                if latest_size_in_mb + per_frame_mb * num_frames >= self._meta.data_files_size_in_mb:
                    chunk_idx, file_idx = update_chunk_file_indices(chunk_idx, file_idx, self._meta.chunks_size)
                    self.close_writer()
                    self._current_file_start_frame = global_frame_index

            path = self._root / self._meta.data_path.format(chunk_index=chunk_idx, file_index=file_idx)
            path.parent.mkdir(parents=True, exist_ok=True)
            for start in range(0, num_frames, self._rows_per_group):
                stop = min(start + self._rows_per_group, num_frames)
                columns = {
                    key: (self._spilled[key][start:stop] if key in SPILLED_KEYS else episode_buffer[key][start:stop])
                    for key in hf_features
                }
                table = arrow_table(columns, hf_features)
                if not self._pq_writer:  # lerobot's settings, but no dictionary for the cloud floats (never repeat; 2x the time)
                    dictionary = [name for name in table.column_names if name != CLOUD_KEY]
                    self._pq_writer = pq.ParquetWriter(path, schema=table.schema, compression="snappy", use_dictionary=dictionary)
                self._pq_writer.write_table(table)

            metadata = {
                "data/chunk_index": chunk_idx,
                "data/file_index": file_idx,
                "dataset_from_index": global_frame_index,
                "dataset_to_index": global_frame_index + num_frames,
            }
            self._latest_episode = {"index": np.asarray(episode_buffer["index"]), **metadata}
            self._recorded_frames += num_frames
            return metadata

    return BoundedEpisodeWriter


def create_bounded_dataset(
    repo_id: str,
    fps: int,
    features: dict,
    root: Path,
    rgb_encoder: Any | None = None,
    rows_per_group: int = ROWS_PER_GROUP,
):
    """A write-mode `LeRobotDataset` (lerobot's `create`) whose writer is `BoundedEpisodeWriter`
    with `BlockingVideoEncoder`; use `add_frame` / `save_episode` / `finalize` as usual."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    missing = [key for key in SPILLED_KEYS if key not in features]
    if missing:
        raise ValueError(f"a ved-data dataset needs the features {', '.join(missing)} (see dataset_features)")
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features, root=root, use_videos=True,
                                    rgb_encoder=rgb_encoder)
    writer = dataset.writer
    encoder = _blocking_video_encoder_class()(
        fps=fps, rgb_encoder=writer._rgb_encoder, depth_encoder=writer._depth_encoder,
        queue_maxsize=ENCODER_QUEUE_FRAMES, encoder_threads=writer._encoder_threads,
    )
    dataset.writer = _bounded_writer_class()(
        meta=dataset.meta, root=dataset.root, rgb_encoder=writer._rgb_encoder, depth_encoder=writer._depth_encoder,
        encoder_threads=writer._encoder_threads, batch_encoding_size=1, streaming_encoder=encoder,
        rows_per_group=rows_per_group,
    )
    writer._finalized = True  # the replaced writer holds nothing to flush; keep its __del__ from finalizing the metadata
    return dataset
