"""``dlnet export nerfstudio`` on a synthetic drive run with GT depth and poses: transforms.json's cameras (OpenGL
convention) and intrinsics (pixel centers at +0.5) against the renderer's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.reconstruct.export_nerfstudio import export_nerfstudio


@pytest.fixture(scope="module")
def ns(export_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("ns") / "data"
    summary = export_nerfstudio(export_run, out)
    return out, summary, json.loads((out / "transforms.json").read_text())


def test_camera_centres_and_viewing_directions_match_the_gt(ns, export_drive):
    out, summary, tf = ns
    gt = export_drive.poses
    assert summary["images"] == len(tf["frames"]) == 8
    for f in tf["frames"]:
        assert (out / f["file_path"]).is_file()
        i = int(f["file_path"].split("/")[-1][:6])
        M = np.asarray(f["transform_matrix"])
        assert M.shape == (4, 4)
        np.testing.assert_allclose(M[:3, 3], gt[i][:3, 3], atol=1e-6)  # camera centre
        forward = -M[:3, 2]  # OpenGL: the camera looks along -z ...
        up = M[:3, 1]  # ... with +y up
        np.testing.assert_allclose(forward, gt[i][:3, 2], atol=1e-6)  # our z forward
        np.testing.assert_allclose(up, -gt[i][:3, 1], atol=1e-6)  # our y points down
        np.testing.assert_allclose(M[:3, 0], gt[i][:3, 0], atol=1e-6)
        assert np.linalg.det(M[:3, :3]) == pytest.approx(1.0)


def test_intrinsics_cast_each_pixel_through_its_gt_ray(ns, export_drive):
    """nerfstudio's ray of pixel (i, j) goes through (i + 0.5, j + 0.5): ((x - cx) / fx, -(y - cy) / fy, -1) in the
    OpenGL camera. It must be the renderer's ray of that pixel of the saved (cropped) frame."""
    _, _, tf = ns
    assert (tf["camera_model"], tf["w"], tf["h"]) == ("OPENCV", 624, 192)
    assert all(tf[k] == 0.0 for k in ("k1", "k2", "p1", "p2"))
    K = export_drive.K_saved
    i, j = np.array([0, 100, 623]), np.array([0, 50, 191])
    ns_dir = np.stack([(i + 0.5 - tf["cx"]) / tf["fl_x"], -(j + 0.5 - tf["cy"]) / tf["fl_y"], -np.ones(3)], 1)
    gt_dir = np.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], np.ones(3)], 1)  # x right, y down, z fwd
    np.testing.assert_allclose(ns_dir * [1, -1, -1], gt_dir, atol=1e-12)


def test_sparse_points_and_images(ns, export_run, read_cloud):
    out, _, tf = ns
    assert tf["ply_file_path"] == "sparse_pc.ply"
    assert (out / "sparse_pc.ply").read_bytes() == (export_run / "cloud.ply").read_bytes()
    assert read_cloud(out / "sparse_pc.ply")[0].shape[0] > 1000
    saved = export_run / "frames" / "000003.png"
    assert (out / "images" / "000003.png").read_bytes() == saved.read_bytes()


def test_existing_folder_needs_force(export_run, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "x").write_text("x")
    with pytest.raises(DlnetError, match="not empty"):
        export_nerfstudio(export_run, out)
    assert [p.name for p in out.iterdir()] == ["x"]
    export_nerfstudio(export_run, out, force=True)
    assert (out / "transforms.json").is_file() and not (out / "x").exists()
