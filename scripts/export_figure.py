"""The README's picture of `dlnet export colmap` (docs/export_colmap.png), rendered from an export read back with
pycolmap: one saved frame with its 2D observations (colored by track length), and a top view of the 3D points with
the cameras.

    dlnet reconstruct examples/drive/video.mp4 -K examples/drive/K.txt --gps examples/drive/gps.csv \\
        --save-frames --every 3 -o /tmp/recon
    dlnet export colmap /tmp/recon /tmp/colmap
    python scripts/export_figure.py /tmp/colmap docs/export_colmap.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pycolmap  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", type=Path, help="folder of `dlnet export colmap`")
    ap.add_argument("png", type=Path)
    ap.add_argument("--image", type=int, default=2, help="image id to show")
    a = ap.parse_args()
    rec = pycolmap.Reconstruction(str(a.model))
    image = rec.image(a.image)
    rgb = plt.imread(a.model / "images" / image.name)
    fig = plt.figure(figsize=(12, 4.6), dpi=110)
    ax = fig.add_axes([0.01, 0.08, 0.6, 0.84])
    h, w = rgb.shape[:2]
    ax.imshow(rgb, extent=(0, w, h, 0))  # COLMAP: the top-left pixel covers [0, 1] x [0, 1]
    xy = np.array([p.xy for p in image.points2D])
    length = np.array([len(rec.point3D(p.point3D_id).track.elements) for p in image.points2D])
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=length, s=7, cmap="viridis", vmin=1, vmax=length.max())
    ax.set_axis_off()
    ax.set_title(f"{image.name}: {len(xy)} observations (color: track length)")
    fig.colorbar(sc, ax=ax, fraction=0.03, pad=0.01)
    ax = fig.add_axes([0.66, 0.1, 0.32, 0.8])
    pts = np.array([p.xyz for p in rec.points3D.values()])
    col = np.array([p.color for p in rec.points3D.values()]) / 255.0
    ax.scatter(pts[:, 0], pts[:, 2], c=col, s=1.5)
    centres = np.array([im.projection_center() for im in rec.images.values()])
    ax.plot(centres[:, 0], centres[:, 2], "r.-", ms=5, lw=1, label="cameras")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m, forward)")
    ax.set_title(f"top view: {len(pts)} points, {rec.num_images()} cameras")
    ax.legend(loc="upper left")
    a.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.png)
    print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
