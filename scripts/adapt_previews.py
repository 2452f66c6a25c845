"""Before / after pictures of `--adapt` for the README: two previews of the same run side by side, labelled.

    dlnet depth ../shared/data/udacity-lanelines/solidWhiteRight.mp4 --fov 60 -o /tmp/before
    dlnet depth ../shared/data/udacity-lanelines/solidWhiteRight.mp4 --fov 60 --adapt -o /tmp/after
    python scripts/adapt_previews.py /tmp/before/preview_depth.png /tmp/after/preview_depth.png \\
        docs/adapt_solidWhiteRight.jpg
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np


def side_by_side(before: np.ndarray, after: np.ndarray, labels: tuple[str, str], width: int) -> np.ndarray:
    """The two BGR images scaled to the same height next to each other under a white band with their labels, the
    whole scaled to ``width`` pixels."""
    h = min(before.shape[0], after.shape[0])
    size = [(round(im.shape[1] * h / im.shape[0]), h) for im in (before, after)]
    parts = [cv2.resize(im, wh, interpolation=cv2.INTER_AREA) for im, wh in zip((before, after), size, strict=True)]
    gap = np.full((h, 8, 3), 255, np.uint8)
    body = np.hstack([parts[0], gap, parts[1]])
    band = np.full((28, body.shape[1], 3), 255, np.uint8)
    for x, text in ((0, labels[0]), (parts[0].shape[1] + 8, labels[1])):
        cv2.putText(band, text, (x + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    row = np.vstack([band, body])
    return cv2.resize(row, (width, round(row.shape[0] * width / row.shape[1])), interpolation=cv2.INTER_AREA)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path, help="preview of the run without --adapt")
    ap.add_argument("after", type=Path, help="preview of the run with --adapt")
    ap.add_argument("out", type=Path, help="output image (.jpg or .png)")
    ap.add_argument("--labels", nargs=2, default=("bundled weights", "after --adapt (5 min)"))
    ap.add_argument("--width", type=int, default=1600)
    a = ap.parse_args()
    imgs = [cv2.imread(str(p)) for p in (a.before, a.after)]
    for p, im in zip((a.before, a.after), imgs, strict=True):
        if im is None:
            raise SystemExit(f"error: cannot read {p}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.out), side_by_side(imgs[0], imgs[1], tuple(a.labels), a.width), [cv2.IMWRITE_JPEG_QUALITY, 85])


if __name__ == "__main__":
    main()
