"""``dlnet export colmap`` on a synthetic drive run with GT depth and poses: pycolmap reads the model, every 3D point
reprojects onto its 2D observations, and the conventions (pixel centers at +0.5, world-to-camera quaternions,
K of the native crop) agree with the renderer's ground truth, not only with themselves."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.reconstruct.export_colmap import ColmapOptions, export_colmap

pycolmap = pytest.importorskip("pycolmap")


@pytest.fixture(scope="module")
def colmap(export_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("colmap") / "model"
    summary = export_colmap(export_run, out, ColmapOptions(step=8, neighbors=3))
    return out, summary, pycolmap.Reconstruction(str(out))


def _world_to_camera(image) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = image.cam_from_world().matrix()
    return T


def test_pycolmap_reads_it_and_points_reproject_onto_their_observations(colmap):
    out, summary, rec = colmap
    assert rec.num_images() == 8 and rec.num_points3D() == summary["points"] > 500
    assert sorted(p.name for p in (out / "images").iterdir()) == [f"{i:06d}.png" for i in range(8)]
    errors, tracks = [], []
    for p in rec.points3D.values():
        tracks.append(len(p.track.elements))
        for el in p.track.elements:
            image = rec.image(el.image_id)
            uv = image.project_point(p.xyz)  # COLMAP's own projection: its camera model and convention
            errors.append(np.linalg.norm(uv - image.points2D[el.point2D_idx].xy))
    assert len(errors) == summary["observations"]
    assert max(errors) < 1e-6, max(errors)  # the target is 0.5 px; exact GT gives rounding only
    assert np.mean(tracks) > 2.5 and max(tracks) == 7  # neighbors=3: up to 3 frames each side + the source


def test_conventions_match_the_ground_truth(colmap, export_drive):
    _, _, rec = colmap
    cam = rec.camera(1)
    K = export_drive.K_saved
    assert (cam.model_name, cam.width, cam.height) == ("PINHOLE", 624, 192)
    np.testing.assert_allclose(cam.params, [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5], rtol=0, atol=1e-9)
    gt = export_drive.poses
    x0, y0 = export_drive.crop[:2]
    for image_id, image in rec.images.items():
        i = int(image.name[:6])
        np.testing.assert_allclose(_world_to_camera(image), np.linalg.inv(gt[i]), atol=1e-9)
        np.testing.assert_allclose(image.projection_center(), gt[i][:3, 3], atol=1e-9)
        for p2 in image.points2D[:50]:
            X = rec.point3D(p2.point3D_id).xyz
            cam_pt = np.linalg.inv(gt[i]) @ np.append(X, 1.0)
            uv = K[:2, :2] @ (cam_pt[:2] / cam_pt[2]) + K[:2, 2]  # the renderer's projection: centers at integers
            np.testing.assert_allclose(p2.xy, uv + 0.5, atol=1e-6)  # COLMAP: centers at +0.5
            track = rec.point3D(p2.point3D_id).track.elements
            if track[0].image_id == image_id:  # the source frame: a sampled pixel, native crop pixel 3u + 1
                px = p2.xy - 0.5
                assert np.allclose(px, np.round(px), atol=1e-6) and np.all(np.round(px) % 3 == 1)
                u, v = np.round(px).astype(int)
                assert export_drive.depth[i][y0 + v, x0 + u] == pytest.approx(cam_pt[2], rel=1e-5)


def test_colors_come_from_the_observed_pixel(colmap):
    out, _, rec = colmap
    import cv2

    image = rec.image(1)
    img = cv2.cvtColor(cv2.imread(str(out / "images" / image.name)), cv2.COLOR_BGR2RGB)
    for p2 in image.points2D[:100]:
        p = rec.point3D(p2.point3D_id)
        if p.track.elements[0].image_id == 1:
            u, v = np.floor(p2.xy).astype(int)  # COLMAP: pixel (u, v) covers [u, u + 1) x [v, v + 1)
            assert tuple(p.color) == tuple(img[v, u])


def test_bad_input_one_line_errors_nothing_written(export_run, tmp_path):
    (tmp_path / "notarun").mkdir()
    (tmp_path / "notarun" / "x.txt").write_text("x")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    plain = tmp_path / "plain"  # a run without --save-frames
    plain.mkdir()
    run_json = json.loads((export_run / "run.json").read_text())
    del run_json["saved_frames"]
    (plain / "run.json").write_text(json.dumps(run_json))
    for run, out, match in [(tmp_path / "notarun", tmp_path / "o1", "not a dlnet reconstruct run"),
                            (tmp_path / "missing", tmp_path / "o2", "does not exist"),
                            (plain, tmp_path / "o3", "has no saved frames"),
                            (export_run, busy, "not empty")]:
        with pytest.raises(DlnetError, match=match):
            export_colmap(run, out)
    with pytest.raises(DlnetError, match="would replace the run folder"):
        export_colmap(export_run, export_run, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy", "notarun", "plain"]
    assert [p.name for p in busy.iterdir()] == ["keep.txt"]


def test_force_replaces_a_non_empty_folder(export_run, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    s = export_colmap(export_run, out, ColmapOptions(step=32, neighbors=1), force=True)
    assert not (out / "old.txt").exists() and (out / "points3D.txt").is_file() and s["points"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary folders left
