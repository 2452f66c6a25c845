"""TODO docstring."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import atomic_path, write_bytes


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write a binary little-endian PLY (``float x y z``, ``uchar red green blue``) with Open3D.

    Args:
        points: (N, 3) float, meters (stored as float32).
        colors: (N, 3) uint8 RGB, or None.
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.size == 0:
        pts = np.zeros((0, 3), np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    cols = None
    if colors is not None:
        cols = np.asarray(colors)
        if cols.dtype != np.uint8:
            raise ValueError(f"colors must be uint8, got {cols.dtype}")
        cols = cols.reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"{len(pts)} points but {len(cols)} colors")
    if len(pts) == 0:  # Open3D refuses to write an empty cloud: write the (valid) header ourselves
        props = "property float x\nproperty float y\nproperty float z\n"
        if cols is not None:
            props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        header = f"ply\nformat binary_little_endian 1.0\nelement vertex 0\n{props}end_header\n"
        write_bytes(path, header.encode("ascii"))
        return
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.ascontiguousarray(pts))
    if cols is not None:
        pcd.point.colors = o3d.core.Tensor(np.ascontiguousarray(cols))
    with atomic_path(path) as tmp:
        if not o3d.t.io.write_point_cloud(str(tmp), pcd, write_ascii=False, compressed=False):
            raise DlnetError(f"Open3D could not write {path}")


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a PLY point cloud -> points (N, 3) float32, colors (N, 3) uint8 or None."""
    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"point cloud {path} does not exist")
    with open(path, "rb") as f:
        head = f.read(512)
    if not head.startswith(b"ply"):
        raise DlnetError(f"point cloud {path} is not a PLY file")
    if re.search(rb"element vertex 0\s", head):
        has_color = b"property uchar red" in head
        return np.zeros((0, 3), np.float32), (np.zeros((0, 3), np.uint8) if has_color else None)
    import open3d as o3d

    pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point:
        raise DlnetError(f"point cloud {path} could not be read (malformed PLY)")
    pts = pcd.point.positions.numpy().astype(np.float32)
    cols = None
    if "colors" in pcd.point:
        c = pcd.point.colors.numpy()
        if c.dtype != np.uint8:
            c = np.clip(np.round(c.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        cols = c
    return pts, cols
