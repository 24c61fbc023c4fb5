"""The compact on-disk form of an episode's embodiment masks.

A ``(T, H, W)`` bool stack is bit-packed row-major with ``np.packbits`` and compressed with
``zlib`` (level 6) behind a 16-byte header (magic ``VEDM``, format version, T, H, W as
little-endian uint32). Masks are large uniform regions, so this needs no image codec. Kept apart
from :mod:`ved_data.perception.masks` so that reading and writing artifacts does not depend on how
masks are computed (stage code fingerprints follow imports).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ved_data.errors import VedError

_ENCODING_MAGIC = b"VEDM"
_ENCODING_VERSION = 1
_HEADER = struct.Struct("<4sIIII")
_MASK_READ_BYTES = 1 << 20


def encode_masks(masks: np.ndarray) -> bytes:
    """``(T, H, W)`` bool masks -> bytes (header + zlib of ``np.packbits``; see module docstring)."""
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.dtype != np.bool_:
        raise VedError(f"encode_masks: expected a (T, H, W) bool array, got {masks.dtype} {masks.shape}")
    t, h, w = masks.shape
    header = _HEADER.pack(_ENCODING_MAGIC, _ENCODING_VERSION, t, h, w)
    return header + zlib.compress(np.packbits(masks, axis=None).tobytes(), 6)


def decode_masks(data: bytes) -> np.ndarray:
    """Inverse of :func:`encode_masks`: bytes -> ``(T, H, W)`` bool."""
    if len(data) < _HEADER.size:
        raise VedError(f"decode_masks: {len(data)} bytes is shorter than the {_HEADER.size}-byte header")
    magic, version, t, h, w = _HEADER.unpack_from(data)
    if magic != _ENCODING_MAGIC or version != _ENCODING_VERSION:
        raise VedError(f"decode_masks: not a ved-data mask stream (magic {magic!r}, version {version})")
    try:
        packed = np.frombuffer(zlib.decompress(data[_HEADER.size:]), dtype=np.uint8)
    except zlib.error as exc:
        raise VedError(f"decode_masks: corrupt mask stream ({exc})") from exc
    count = t * h * w
    if packed.size != (count + 7) // 8:
        raise VedError(f"decode_masks: {packed.size} packed bytes, expected {(count + 7) // 8} for {t}x{h}x{w}")
    return np.unpackbits(packed, count=count).astype(bool).reshape(t, h, w)


def iter_decode_masks(path: Path) -> Iterator[np.ndarray]:
    """The frames of a mask stream (`write_masks`) one (H, W) bool at a time, decompressed as they
    are needed: a long episode's masks never sit in memory together."""
    with open(path, "rb") as stream:
        header = stream.read(_HEADER.size)
        if len(header) < _HEADER.size:
            decode_masks(header)  # raises the format's own error
        magic, version, count, height, width = _HEADER.unpack(header)
        if magic != _ENCODING_MAGIC or version != _ENCODING_VERSION:
            decode_masks(header)
        bits = height * width
        inflate = zlib.decompressobj()
        pending = bytearray()
        consumed_bits = 0  # bits of `pending`'s first byte already handed out
        for _ in range(count):
            need = (consumed_bits + bits + 7) // 8
            while len(pending) < need:
                chunk = stream.read(_MASK_READ_BYTES)
                if not chunk:
                    pending += inflate.flush()
                    if len(pending) < need:
                        raise VedError(f"{path}: mask stream ends before frame {_ + 1} of {count}")
                    break
                pending += inflate.decompress(chunk)
            unpacked = np.unpackbits(np.frombuffer(bytes(pending[:need]), dtype=np.uint8))
            yield unpacked[consumed_bits:consumed_bits + bits].astype(bool).reshape(height, width)
            end_bit = consumed_bits + bits
            del pending[: end_bit // 8]
            consumed_bits = end_bit % 8


class PackedMaskStore:
    """An episode's masks while a stage works on them: one bit-packed row per frame in a scratch
    file, so that memory holds a few frames, not the episode (a 10-minute 720p episode is 16.6 GB
    of bools, 2 GB of bits). ``store[t]`` unpacks frame ``t`` to ``(H, W)`` bool, ``store[t] = mask``
    packs it; ``area(t)`` counts its pixels.

    Rows are read and written with positional file I/O (``os.pread`` / ``os.pwrite``, safe from
    several threads), not a memory map: the pages of a mapped file count in the process's resident
    memory once touched, so a mapped store grew the masks stage's RSS by every frame's bits
    (measured: +150 MB over 900 frames of 720p, ~2 GB for a 10-minute episode)."""

    def __init__(self, path: Path, count: int, height: int, width: int):
        self.path = Path(path)
        self.shape = (int(count), int(height), int(width))
        self.ndim = 3
        self._bits = height * width
        self._row_bytes = (self._bits + 7) // 8
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        os.ftruncate(self._fd, max(1, count) * self._row_bytes)
        self._areas = np.zeros(count, dtype=np.int64)

    def _packed(self, t: int) -> np.ndarray:
        if not 0 <= t < self.shape[0]:
            raise IndexError(f"mask store: frame {t} outside 0..{self.shape[0] - 1}")
        return np.frombuffer(os.pread(self._fd, self._row_bytes, t * self._row_bytes), dtype=np.uint8)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, t: int) -> np.ndarray:
        return np.unpackbits(self._packed(t), count=self._bits).astype(bool).reshape(self.shape[1:])

    def __setitem__(self, t: int, mask: np.ndarray) -> None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape[1:]:
            raise VedError(f"mask store: frame {t} is {mask.shape}, the episode's frames are {self.shape[1:]}")
        if not 0 <= t < self.shape[0]:
            raise IndexError(f"mask store: frame {t} outside 0..{self.shape[0] - 1}")
        os.pwrite(self._fd, np.packbits(mask, axis=None).tobytes(), t * self._row_bytes)
        self._areas[t] = int(np.count_nonzero(mask))

    def area(self, t: int) -> int:
        return int(self._areas[t])

    def areas(self) -> np.ndarray:
        return self._areas.copy()

    def write(self, path: Path) -> None:
        """The stream :func:`encode_masks` would write for the stacked frames, written frame by frame."""
        count, height, width = self.shape
        compressor = zlib.compressobj(6)
        leftover = np.zeros(0, dtype=bool)          # bits of the last frame that did not fill a byte
        with open(path, "wb") as out:
            out.write(_HEADER.pack(_ENCODING_MAGIC, _ENCODING_VERSION, count, height, width))
            for t in range(count):
                bits = np.unpackbits(self._packed(t), count=self._bits).astype(bool)
                if leftover.size:
                    bits = np.concatenate([leftover, bits])
                whole = bits.size - bits.size % 8
                out.write(compressor.compress(np.packbits(bits[:whole]).tobytes()))
                leftover = bits[whole:]
            if leftover.size:
                out.write(compressor.compress(np.packbits(leftover).tobytes()))
            out.write(compressor.flush())

    def close(self) -> None:
        """Drop the scratch file."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self.path.unlink(missing_ok=True)

