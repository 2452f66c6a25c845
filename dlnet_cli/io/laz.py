"""Georeferenced point clouds as LAZ (LAS 1.4, point format 7: x y z + 16-bit RGB; ``laspy`` with the ``lazrs``
backend), the CRS in the file (a WKT VLR), coordinates stored as integers of :data:`LAS_SCALE` m around an offset.
Written in chunks (the fused cloud streams from disk) and atomically. CloudCompare, PDAL, QGIS and LAStools read
it."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from dlnet_cli.io.atomic import atomic_path
from dlnet_cli.io.ply import VERTEX_DTYPE

LAS_SCALE = 0.001
"""Coordinate resolution (m) in the file: quantisation error <= 0.5 mm per axis."""


def write_laz(
    path: str | Path,
    chunks: Iterable[np.ndarray],
    transform: Callable[[np.ndarray], np.ndarray],
    crs,
    offset: np.ndarray,
) -> int:
    """Write ``chunks`` of :data:`~dlnet_cli.io.ply.VERTEX_DTYPE` records as a compressed LAZ, atomically.

    Args:
        path: the ``.laz`` file.
        chunks: the cloud's records (x y z in the source frame, uint8 RGB).
        transform: (N, 3) source points -> (N, 3) points in ``crs`` (e.g. UTM easting, northing, height; meters).
        crs: the ``pyproj.CRS`` of the transformed points, stored in the file.
        offset: (3,) the file's coordinate offset (m, in ``crs``; e.g. the first camera's position, rounded).

    Returns:
        The number of points.
    """
    import laspy

    header = laspy.LasHeader(point_format=7, version="1.4")
    header.offsets = np.round(np.asarray(offset, np.float64), 0)
    header.scales = np.full(3, LAS_SCALE)
    header.add_crs(crs)
    n = 0
    with atomic_path(path) as tmp, laspy.open(tmp, mode="w", header=header, do_compress=True,
                                             laz_backend=laspy.LazBackend.Lazrs) as writer:
        for rec in chunks:
            if rec.dtype != VERTEX_DTYPE or not len(rec):
                continue
            xyz = transform(np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64))
            pts = laspy.ScaleAwarePointRecord.zeros(len(rec), header=header)
            pts.x, pts.y, pts.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            for c in ("red", "green", "blue"):
                setattr(pts, c, rec[c].astype(np.uint16) * 257)  # 8 -> 16 bit
            writer.write_points(pts)
            n += len(rec)
    return n


def read_laz(path: str | Path) -> tuple[np.ndarray, np.ndarray, object]:
    """A LAZ / LAS file's points (N, 3) float64 (m, in its CRS), colors (N, 3) uint8 and its ``pyproj.CRS``."""
    import laspy

    las = laspy.read(path)
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    rgb = (np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], axis=1) // 257)
    return xyz, rgb.astype(np.uint8), las.header.parse_crs()
