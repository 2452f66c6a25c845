"""PLY point clouds, the one place that knows the format every dlnet PLY uses: binary little-endian, one ``vertex``
element of ``float x y z`` (+ ``uchar red green blue``), optionally an ``edge`` element of ``int vertex1 vertex2``
(the camera path). Files are written atomically (:mod:`dlnet_cli.io.atomic`); Open3D, MeshLab and CloudCompare
read them.

* :func:`write_ply`: whole arrays at once (points, colors, edges);
* :func:`ply_writer`: a streaming writer for clouds produced in chunks of :data:`VERTEX_DTYPE` records (the voxel
  fusion's spilled and in-memory voxels), the vertex count given up front;
* :func:`vertex_records`: (N, 3) points + (N, 3) uint8 colors -> :data:`VERTEX_DTYPE` records.

(Meshes are Open3D's to write: :class:`dlnet_cli.reconstruct.fusion.TsdfMesher`.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dlnet_cli.io.atomic import atomic_path

VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
"""One colored vertex as stored in the file (15 bytes, no padding)."""

_XYZ_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
_EDGE_DTYPE = np.dtype([("vertex1", "<i4"), ("vertex2", "<i4")])


def ply_header(vertices: int, colors: bool = True, edges: int | None = None, comment: str | None = None) -> bytes:
    """The ASCII header of a PLY with ``vertices`` vertices (with or without colors) and, unless None, ``edges``
    edges.

    >>> ply_header(2, colors=False, edges=1).decode().splitlines()[2:]
    ['element vertex 2', 'property float x', 'property float y', 'property float z', 'element edge 1', \
'property int vertex1', 'property int vertex2', 'end_header']
    """
    lines = ["ply", "format binary_little_endian 1.0"]
    if comment:
        lines.append(f"comment {comment}")
    lines += [f"element vertex {int(vertices)}", "property float x", "property float y", "property float z"]
    if colors:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    if edges is not None:
        lines += [f"element edge {int(edges)}", "property int vertex1", "property int vertex2"]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def vertex_records(points: np.ndarray, colors: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) float points (stored as float32) and (N, 3) uint8 RGB colors (or None) -> PLY vertex records."""
    pts = np.asarray(points)
    if pts.size == 0:
        pts = np.zeros((0, 3), np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    rec = np.empty(len(pts), dtype=VERTEX_DTYPE if colors is not None else _XYZ_DTYPE)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        cols = np.asarray(colors)
        if cols.dtype != np.uint8:
            raise ValueError(f"colors must be uint8, got {cols.dtype}")
        cols = cols.reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"{len(pts)} points but {len(cols)} colors")
        rec["red"], rec["green"], rec["blue"] = cols[:, 0], cols[:, 1], cols[:, 2]
    return rec


def write_ply(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    edges: np.ndarray | None = None,
    comment: str | None = None,
) -> None:
    """Write a PLY of ``points`` (N, 3) (meters; float32 in the file), ``colors`` (N, 3) uint8 RGB or None and
    ``edges`` (E, 2) vertex indices or None, atomically."""
    rec = vertex_records(points, colors)
    edge = None
    if edges is not None:
        e = np.asarray(edges).reshape(-1, 2)
        edge = np.empty(len(e), _EDGE_DTYPE)
        edge["vertex1"], edge["vertex2"] = e[:, 0], e[:, 1]
    header = ply_header(len(rec), colors is not None, len(edge) if edge is not None else None, comment)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(rec.tobytes())
        if edge is not None:
            fh.write(edge.tobytes())


@contextmanager
def ply_writer(path: str | Path, vertices: int, comment: str | None = None) -> Iterator[Callable[[np.ndarray], None]]:
    """Stream a colored cloud of ``vertices`` points (known up front) into a PLY, chunk by chunk, atomically::

        with ply_writer("cloud.ply", n, comment="dlnet fused point cloud") as write:
            for chunk in chunks:  # VERTEX_DTYPE records
                write(chunk)

    Leaving the block through an exception, or with a vertex count other than ``vertices``, leaves no file.
    """
    written = 0

    def write(records: np.ndarray) -> None:
        nonlocal written
        if records.dtype != VERTEX_DTYPE:
            raise ValueError(f"PLY chunks must be VERTEX_DTYPE records, got {records.dtype}")
        fh.write(records.tobytes())
        written += len(records)

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(ply_header(vertices, colors=True, comment=comment))
        yield write
        if written != vertices:
            raise ValueError(f"{path}: the header says {vertices} vertices, {written} were written")
