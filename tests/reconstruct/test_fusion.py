"""Depth filtering, back-projection, streaming voxel fusion (with spilling), PLY output and the TSDF mesh."""

from __future__ import annotations

import numpy as np
import pytest

from dlnet_cli.geometry.projection import backproject_np
from dlnet_cli.reconstruct.fusion import TsdfMesher, VoxelFusion, valid_depth_mask

K = np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]])


def test_valid_mask_drops_far_invalid_and_flying_pixels():
    d = np.full((48, 64), 5.0, np.float32)
    d[:, 32:] = 20.0  # a depth edge
    d[:4] = 0.0  # sky / no depth
    d[40:, :8] = 60.0  # beyond max depth
    m = valid_depth_mask(d, max_depth=40.0)
    assert not m[:5].any()  # the holes and the row next to them
    assert not m[10:30, 31:33].any()  # both sides of the edge
    assert m[10:30, 5:30].all() and m[10:30, 34:60].all()
    assert not m[40:, :8].any()
    # a smooth ramp (a plane at an angle) is kept
    ramp = np.linspace(5, 6, 64, dtype=np.float32)[None].repeat(48, 0)
    assert valid_depth_mask(ramp, 40.0)[1:-1, 1:-1].all()


def test_backproject_pixel_centres():
    d = np.zeros((48, 64), np.float32)
    d[23, 31] = 2.0
    d[0, 0] = 4.0
    pts, idx = backproject_np(d, K)
    assert sorted(idx.tolist()) == [0, 23 * 64 + 31]
    p = dict(zip(idx.tolist(), pts.tolist(), strict=True))
    np.testing.assert_allclose(p[23 * 64 + 31], [-0.02, -0.02, 2.0], atol=1e-6)
    np.testing.assert_allclose(p[0], [-31.5 / 50 * 4, -23.5 / 50 * 4, 4.0], atol=1e-6)


def test_voxel_fusion_means_positions_and_colors(tmp_path):
    f = VoxelFusion(voxel=1.0)
    f.add(np.array([[0.1, 0.1, 0.1], [0.3, 0.5, 0.9]], np.float32), np.array([[0, 0, 0], [100, 50, 10]], np.uint8))
    f.add(np.array([[0.2, 0.3, 0.2], [5.5, 5.5, 5.5]], np.float32), np.array([[200, 100, 20], [9, 9, 9]], np.uint8))
    pts, cols = f.points()
    order = np.argsort(pts[:, 0])
    pts, cols = pts[order], cols[order]
    np.testing.assert_allclose(pts[0], [0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_array_equal(cols[0], [100, 50, 10])
    np.testing.assert_allclose(pts[1], [5.5, 5.5, 5.5])
    # negative coordinates get their own voxels (floor, not truncation)
    g = VoxelFusion(voxel=1.0)
    g.add(np.array([[-0.1, 0, 0], [0.1, 0, 0]], np.float32), np.zeros((2, 3), np.uint8))
    assert len(g.points()[0]) == 2


def test_spilling_far_voxels_gives_the_same_cloud(tmp_path, read_cloud):
    rng = np.random.default_rng(0)
    batches = []
    for i in range(30):  # a "drive" along z: each frame sees points near its position
        p = rng.uniform([-5, 0, i], [5, 2, i + 10], size=(2000, 3)).astype(np.float32)
        batches.append((p, rng.integers(0, 255, (2000, 3), dtype=np.uint8), np.array([0.0, 0.0, float(i)])))
    a = VoxelFusion(voxel=0.5)
    b = VoxelFusion(voxel=0.5, keep_radius=14.0, merge_every=3000, spill_dir=tmp_path, tile=8)
    for p, c, pos in batches:
        a.add(p, c, pos)
        b.add(p, c, pos)
    b.merge()
    assert b.spilled > 0 and b.in_memory < len(a.points()[0])  # memory bounded: part of the map was spilled
    n = b.write_ply(tmp_path / "cloud.ply")
    pa, ca = a.points()
    pb, cb = read_cloud(tmp_path / "cloud.ply")  # the PLY is standard: Open3D reads it
    assert n == len(pb) == len(pa)
    ka = np.lexsort(pa.T)
    kb = np.lexsort(pb.T)
    np.testing.assert_allclose(pa[ka], pb[kb], atol=1e-5)
    np.testing.assert_array_equal(ca[ka], cb[kb])
    b.close()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".dlnet-fusion")]


def test_tsdf_mesh_of_a_plane(tmp_path):
    depth = np.full((48, 64), 3.0, np.float32)
    rgb = np.full((48, 64, 3), 128, np.uint8)
    m = TsdfMesher(voxel=0.05, max_depth=10.0, K=K, size=(64, 48))
    for dx in (0.0, 0.05, 0.1):
        pose = np.eye(4)
        pose[0, 3] = dx
        m.integrate(rgb, depth, pose)
    got = m.write(tmp_path / "mesh.ply")
    assert got is not None and got[1] > 100
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    z = np.asarray(mesh.vertices)[:, 2]
    assert np.median(z) == pytest.approx(3.0, abs=0.05)
    empty = TsdfMesher(voxel=0.05, max_depth=10.0, K=K, size=(64, 48))
    assert empty.write(tmp_path / "empty.ply") is None and not (tmp_path / "empty.ply").exists()
