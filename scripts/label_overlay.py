#!/usr/bin/env python
"""Draw one hand-drawn real-frame label (tests/data/real_labels/<dataset>/<frame>.json) on its image.

Why: the labels are ground truth for the arm and held-object masks, and a reviewer should be able to
see at a glance what each one claims. Arm pixels are tinted red, held-object pixels blue, and the
doubtful `ignore` bands yellow; every polygon is outlined in the same colour.

    .venv/bin/python scripts/label_overlay.py tests/data/real_labels/zed_pour_bottle/1740349027.json
    .venv/bin/python scripts/label_overlay.py LABEL.json --out overlay.jpg --crop 360 120 640 420 --scale 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ARM_BGR = (40, 40, 230)
OBJECT_BGR = (230, 120, 20)
IGNORE_BGR = (0, 215, 255)
LAYERS = (("arm", ARM_BGR), ("object", OBJECT_BGR), ("ignore", IGNORE_BGR))


def rasterize(polygons: list[list[list[float]]], height: int, width: int) -> np.ndarray:
    """Boolean mask of the union of polygons (pixel coordinates, x right, y down)."""
    mask = np.zeros((height, width), np.uint8)
    for polygon in polygons:
        cv2.fillPoly(mask, [np.round(np.asarray(polygon, dtype=np.float64)).astype(np.int32)], 1)
    return mask.astype(bool)


def render_overlay(label: dict, image: np.ndarray, alpha: float = 0.35) -> np.ndarray:
    """The image with each label layer tinted and outlined; later layers (ignore) are drawn on top."""
    height, width = image.shape[:2]
    out = image.astype(np.float32)
    for key, colour in LAYERS:
        mask = rasterize(label.get(key, []), height, width)
        out[mask] = (1.0 - alpha) * out[mask] + alpha * np.asarray(colour, np.float32)
    out = out.astype(np.uint8)
    for key, colour in LAYERS:
        for polygon in label.get(key, []):
            points = np.round(np.asarray(polygon, dtype=np.float64)).astype(np.int32)
            cv2.polylines(out, [points], isClosed=True, color=colour, thickness=1, lineType=cv2.LINE_AA)
    return out


def _legend(image: np.ndarray, text: str) -> None:
    scale = max(0.4, image.shape[1] / 1600)
    for colour, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, (6, int(22 * scale / 0.5)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("label", type=Path, help="a label json under tests/data/real_labels/")
    parser.add_argument("--out", type=Path, help="output image (.png or .jpg); default: <label stem>_overlay.png here")
    parser.add_argument("--data-root", type=Path, help="folder the label's image paths are relative to (default: tests/data)")
    parser.add_argument("--alpha", type=float, default=0.35, help="tint strength, 0..1")
    parser.add_argument("--crop", type=int, nargs=4, metavar=("X0", "Y0", "X1", "Y1"), help="keep only this region")
    parser.add_argument("--scale", type=float, default=1.0, help="resize the (cropped) result by this factor, e.g. 2 for small hands")
    parser.add_argument("--max-width", type=int, help="downscale the result to at most this width")
    parser.add_argument("--jpeg-quality", type=int, default=85)
    args = parser.parse_args(argv)

    label = json.loads(args.label.read_text())
    data_root = args.data_root or args.label.resolve().parents[2]
    image_path = data_root / label["image"]
    image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if image is None:
        print(f"{args.label}: cannot read image {image_path}", file=sys.stderr)
        return 1
    if image.shape[:2] != (label["height"], label["width"]):
        print(f"{args.label}: image {image_path} is {image.shape[1]}x{image.shape[0]}, label says "
              f"{label['width']}x{label['height']}", file=sys.stderr)
        return 1

    out = render_overlay(label, image, args.alpha)
    if args.crop:
        x0, y0, x1, y1 = args.crop
        out = out[y0:y1, x0:x1].copy()
    if args.scale != 1.0:
        out = cv2.resize(out, None, fx=args.scale, fy=args.scale,
                         interpolation=cv2.INTER_NEAREST if args.scale > 1 else cv2.INTER_AREA)
    if args.max_width and out.shape[1] > args.max_width:
        factor = args.max_width / out.shape[1]
        out = cv2.resize(out, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    held = "held object" if label.get("held") else "no object held"
    _legend(out, f"{Path(label['image']).parent.parent.name}/{Path(label['image']).stem}: arm red, {held} blue, ignore yellow")

    out_path = args.out or Path(f"{args.label.stem}_overlay.png")
    params = [cv2.IMWRITE_JPEG_QUALITY, args.jpeg_quality] if out_path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(out_path), out, params):
        print(f"cannot write {out_path}", file=sys.stderr)
        return 1
    print(out_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
