"""PLY files (io/ply.py): colored, uncolored and empty clouds, the camera path's edges, the streaming writer; what
Open3D reads back, and the exact byte layout (binary little-endian, float x y z, uchar red green blue)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.io.ply import VERTEX_DTYPE, ply_header, ply_writer, vertex_records, write_ply


def _split(path: Path) -> tuple[list[str], bytes]:
    """Header lines and the binary body of a PLY (numpy-level reading, independent of Open3D)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return data[:end].decode("ascii").splitlines(), data[end:]


def test_colored_ply_round_trips_through_open3d(tmp_path: Path, read_cloud) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * 10
    cols = rng.integers(0, 256, (500, 3), dtype=np.uint8)
    path = tmp_path / "cloud.ply"
    write_ply(path, pts, cols)
    header, body = _split(path)
    assert header == ["ply", "format binary_little_endian 1.0", "element vertex 500", "property float x",
                      "property float y", "property float z", "property uchar red", "property uchar green",
                      "property uchar blue", "end_header"]
    rec = np.frombuffer(body, VERTEX_DTYPE)  # 15 bytes a vertex, nothing after
    np.testing.assert_array_equal(np.stack([rec["x"], rec["y"], rec["z"]], 1), pts.astype(np.float32))
    p2, c2 = read_cloud(path)  # what users' tools see
    np.testing.assert_array_equal(p2, pts.astype(np.float32))
    np.testing.assert_array_equal(c2, cols)
    write_ply(tmp_path / "nocolor.ply", pts[:3])
    p3, c3 = read_cloud(tmp_path / "nocolor.ply")
    assert c3 is None and len(p3) == 3
    assert "property uchar red" not in _split(tmp_path / "nocolor.ply")[0]
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    header, body = _split(tmp_path / "empty.ply")
    assert "element vertex 0" in header and "property uchar blue" in header and body == b""
    with pytest.raises(ValueError, match="colors"):
        write_ply(tmp_path / "bad.ply", pts, cols.astype(np.float32))
    with pytest.raises(ValueError, match="500 points but 3 colors"):
        write_ply(tmp_path / "bad.ply", pts, cols[:3])
    assert not (tmp_path / "bad.ply").exists()


def test_edges_make_a_line_set(tmp_path: Path) -> None:
    import open3d as o3d

    pts = np.arange(12, dtype=np.float64).reshape(4, 3)
    write_ply(tmp_path / "path.ply", pts, np.full((4, 3), 255, np.uint8), edges=[[0, 1], [1, 2], [2, 3]],
              comment="a path")
    header, body = _split(tmp_path / "path.ply")
    assert header[2] == "comment a path" and header[-4:] == ["element edge 3", "property int vertex1",
                                                             "property int vertex2", "end_header"]
    assert len(body) == 4 * VERTEX_DTYPE.itemsize + 3 * 8
    lines = o3d.io.read_line_set(str(tmp_path / "path.ply"))
    np.testing.assert_array_equal(np.asarray(lines.lines), [[0, 1], [1, 2], [2, 3]])
    np.testing.assert_array_equal(np.asarray(lines.points), pts)


def test_streaming_writer_equals_the_one_shot_writer(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(100, 3))
    cols = rng.integers(0, 256, (100, 3), dtype=np.uint8)
    rec = vertex_records(pts, cols)
    with ply_writer(tmp_path / "chunks.ply", 100, comment="c") as write:
        for chunk in np.array_split(rec, 7):
            write(chunk)
    write_ply(tmp_path / "whole.ply", pts, cols, comment="c")
    assert (tmp_path / "chunks.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()
    assert (tmp_path / "chunks.ply").read_bytes().startswith(ply_header(100, comment="c"))
    with pytest.raises(ValueError, match="header says 100 vertices, 50 were written"):
        with ply_writer(tmp_path / "short.ply", 100) as write:
            write(rec[:50])
    assert not list(tmp_path.glob("*short*")) and not list(tmp_path.glob(".*"))  # nothing left behind
