"""Hand-drawn labels of real RGB-D frames: the person's arm and the held object, per pixel.

Why: generated episodes say how the pipeline does on what the generator models; real sensor
captures fail in ways it does not (forearms behind invalid depth, objects pressed into the
fingers, overexposed skin). The repository keeps a few real frames with outlines drawn by eye
(``tests/data/real_labels/README.md`` says how), and ``ved-data bench real`` scores the masks
against them.

Layout: ``<labels root>/<dataset>/camera.json`` (intrinsics, depth scale, frame rate: what a
``capture.json`` needs) and one ``<frame>.json`` per labelled frame::

    {"image": "<path relative to the data root>", "depth": "...", "width": W, "height": H,
     "arm": [[[x, y], ...], ...], "object": [...], "ignore": [...], "held": bool, "notes": "..."}

Polygons are in pixel coordinates of the full-resolution image; ``ignore`` marks pixels whose
class could not be told by eye (they count for nothing).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ved_data.errors import VedError

CAMERA_FILE = "camera.json"


@dataclass(frozen=True)
class LabelledFrame:
    """One labelled frame: where its images are and what was drawn on it."""

    name: str
    image: Path
    depth: Path
    arm: np.ndarray
    """``(H, W)`` bool: the person's visible arm (hand, forearm, sleeve) minus ``ignore``."""
    held_object: np.ndarray
    """``(H, W)`` bool: the object in the hand (empty when nothing is held) minus ``ignore``."""
    ignore: np.ndarray
    held: bool


@dataclass(frozen=True)
class LabelledSequence:
    """A dataset's labelled frames in time order, with the camera they were taken with."""

    name: str
    camera: dict[str, Any]
    """``capture.json`` fields: ``camera`` (width, height, fx, fy, cx, cy), ``depth_scale``, ``fps``."""
    frames: list[LabelledFrame]


def rasterize(polygons: list, shape: tuple[int, int], source: Path) -> np.ndarray:
    """``(H, W)`` bool union of filled polygons (each a list of ``[x, y]``)."""
    mask = np.zeros(shape, dtype=np.uint8)
    for number, polygon in enumerate(polygons):
        points = np.asarray(polygon, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 3:
            raise VedError(f"{source}: polygon {number} needs >= 3 [x, y] vertices, got shape {points.shape}")
        cv2.fillPoly(mask, [np.round(points).astype(np.int32)], 1)
    return mask.astype(bool)


def load_labelled_frame(path: Path, data_root: Path) -> LabelledFrame:
    """One ``<frame>.json`` label file; image paths resolve against ``data_root``."""
    try:
        label = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise VedError(f"{path}: unreadable label file ({exc})") from exc
    missing = [key for key in ("image", "depth", "width", "height", "arm") if key not in label]
    if missing:
        raise VedError(f"{path}: label file lacks {', '.join(missing)}")
    shape = (int(label["height"]), int(label["width"]))
    ignore = rasterize(label.get("ignore", []), shape, path)
    return LabelledFrame(
        name=Path(path).stem,
        image=Path(data_root) / label["image"],
        depth=Path(data_root) / label["depth"],
        arm=rasterize(label["arm"], shape, path) & ~ignore,
        held_object=rasterize(label.get("object", []), shape, path) & ~ignore,
        ignore=ignore,
        held=bool(label.get("held", bool(label.get("object")))),
    )


def load_labelled_sequence(folder: Path, data_root: Path) -> LabelledSequence:
    """Every labelled frame of one dataset folder, sorted by name (the frames' time order)."""
    folder = Path(folder)
    camera_file = folder / CAMERA_FILE
    if not camera_file.is_file():
        raise VedError(f"{folder}: no {CAMERA_FILE} (intrinsics, depth_scale, fps of the labelled frames)")
    camera = json.loads(camera_file.read_text())
    frames = [load_labelled_frame(p, data_root) for p in sorted(folder.glob("*.json")) if p.name != CAMERA_FILE]
    if not frames:
        raise VedError(f"{folder}: no labelled frames")
    return LabelledSequence(name=folder.name, camera=camera, frames=frames)


def load_labelled_sequences(labels_root: Path, data_root: Path | None = None) -> list[LabelledSequence]:
    """All datasets under ``labels_root`` (each a folder with a :data:`CAMERA_FILE`)."""
    labels_root = Path(labels_root)
    data_root = Path(data_root) if data_root is not None else labels_root.parent
    folders = sorted(p for p in labels_root.iterdir() if (p / CAMERA_FILE).is_file())
    if not folders:
        raise VedError(f"{labels_root}: no labelled datasets (folders with {CAMERA_FILE})")
    return [load_labelled_sequence(folder, data_root) for folder in folders]
