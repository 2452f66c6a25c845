"""Depth previews of real frames for the model card: one row per frame (image | weights A | weights B ...), each
depth map colormapped on its own (magma, near = bright; pixels outside the network's crop black), written as a JPEG.

    python scripts/model_card_previews.py OUT.jpg [LABEL=]WEIGHTS_A [[LABEL=]WEIGHTS_B ...]   # ~20 s, 2-core CPU

Frames: kitti-object-val 000003 and 000008 (parked cars and a van), a frame of each kitti-drives clip
(residential, city, rural: undistorted with its K.txt), and of the two Udacity clips. Never frames of kitti-raw-seq
or kitti-odometry-turn (they are the zero-shot measurements).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.inference.predictor import FramePredictor, NetworkDepth
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.models.weights import load_weights

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
WIDTH = 416  # each tile's width (pixels)


def frames() -> list[tuple[str, np.ndarray, Path | None]]:
    """(label, RGB frame, K.txt or None) of every previewed frame."""
    out = []
    for name in ("000003", "000008"):
        bgr = cv2.imread(str(DATA / "kitti-object-val" / "image_2" / f"{name}.png"))
        out.append((f"kitti-object-val {name}", bgr[..., ::-1], None))
    clips = [("kitti-drives/residential", 120), ("kitti-drives/city", 45), ("kitti-drives/rural", 150),
             ("udacity-lanelines/solidWhiteRight.mp4", 100), ("udacity-calibration/test_video.mp4", 20)]
    for clip, index in clips:
        path = DATA / clip
        video, k = (path / "video.mp4", path / "K.txt") if path.is_dir() else (path, None)
        cap = cv2.VideoCapture(str(video))
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = cap.read()
        cap.release()
        if ok:
            out.append((f"{clip.split('/')[-1].removesuffix('.mp4')} frame {index}", bgr[..., ::-1], k))
    return out


def colorize(depth: np.ndarray) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) BGR magma of the inverse depth, normalised per image; 0 (no depth) black."""
    valid = depth > 0
    disp = np.where(valid, 1.0 / np.maximum(depth, 1e-6), 0.0)
    lo, hi = np.percentile(disp[valid], [2, 98]) if valid.any() else (0.0, 1.0)
    img = cv2.applyColorMap((np.clip((disp - lo) / max(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8),
                            cv2.COLORMAP_MAGMA)
    img[~valid] = 0
    return img


def tile(bgr: np.ndarray, label: str) -> np.ndarray:
    h = round(bgr.shape[0] * WIDTH / bgr.shape[1])
    t = cv2.resize(bgr, (WIDTH, h), interpolation=cv2.INTER_AREA)
    cv2.putText(t, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return t


def main(out: str, weights: list[str]) -> None:
    named = [w.split("=", 1) if "=" in w else (Path(w).stem, w) for w in weights]
    models = [(label, load_weights(path)) for label, path in named]
    rows = []
    for label, rgb, k in frames():
        row = [tile(np.ascontiguousarray(rgb[..., ::-1]), label)]
        K = load_intrinsics(k, (rgb.shape[1], rgb.shape[0])) if k is not None else None
        for name, model in models:
            pred = FramePredictor(NetworkDepth(model), (model.cfg.width, model.cfg.height), intrinsics=K)
            row.append(tile(colorize(pred(np.ascontiguousarray(rgb))), name))
        h = max(t.shape[0] for t in row)
        rows.append(np.hstack([cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in row]))
    cv2.imwrite(out, np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {out}: {len(rows)} frames x {len(models)} weights")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
