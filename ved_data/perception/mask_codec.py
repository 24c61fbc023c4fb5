"""The compact on-disk form of an episode's embodiment masks.

A ``(T, H, W)`` bool stack is bit-packed row-major with ``np.packbits`` and compressed with
``zlib`` (level 6) behind a 16-byte header (magic ``VEDM``, format version, T, H, W as
little-endian uint32). Masks are large uniform regions, so this needs no image codec. Kept apart
from :mod:`ved_data.perception.masks` so that reading and writing artifacts does not depend on how
masks are computed (stage code fingerprints follow imports).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from ved_data.errors import VedError

_ENCODING_MAGIC = b"VEDM"
_ENCODING_VERSION = 1
_HEADER = struct.Struct("<4sIIII")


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
