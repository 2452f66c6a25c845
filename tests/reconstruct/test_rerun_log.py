"""``dlnet reconstruct --rerun``: the recording loads back (rerun-sdk's RRD reader) with one image, depth and pose per
frame on the ``frame`` / ``video_time`` timelines, the exact K, the fused cloud and the path; a missing extra is a
one-line error."""

from __future__ import annotations

import builtins
from collections import defaultdict

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig

rr = pytest.importorskip("rerun")


def _load(path) -> dict[str, list[dict]]:
    """Entity path -> rows (column name -> value) of the recording, static rows included."""
    from rerun.chunk import RrdReader

    rows = defaultdict(list)
    for chunk in RrdReader(path).stream():
        table = chunk.to_record_batch().to_pydict()
        table.pop("rerun.controls.RowId", None)
        for k in range(chunk.num_rows):
            rows[chunk.entity_path].append({name: col[k] for name, col in table.items()})
    return rows


def _mat(flat) -> np.ndarray:
    """Rerun's column-major 3x3 -> (3, 3)."""
    return np.asarray(flat, dtype=np.float64).reshape(3, 3).T


@pytest.fixture(scope="module")
def recording(export_drive, tmp_path_factory):
    out = tmp_path_factory.mktemp("rerun")
    src, pre, dp, pp = export_drive.providers()
    s = run_reconstruct(src, pre, dp, pp, out, ScaleConfig("none"),
                        ReconstructOptions(voxel=0.2, rerun=out / "rec" / "run.rrd", rerun_points=True))
    return out, s, pre, _load(out / "rec" / "run.rrd")


def test_one_image_depth_and_pose_per_frame_with_the_exact_k(recording, export_drive):
    out, s, pre, rows = recording
    assert s["rerun"]["file"] == str(out / "rec" / "run.rrd")
    assert [p.name for p in (out / "rec").iterdir()] == ["run.rrd"]  # no temporary file left
    (pin,) = rows["/world/camera/image"]
    np.testing.assert_allclose(_mat(pin["Pinhole:image_from_camera"][0]), pre.K.K, rtol=1e-6)
    assert pin["Pinhole:resolution"][0] == [208.0, 64.0]
    for entity in ("/world/camera", "/world/camera/image/rgb", "/world/camera/image/depth", "/world/frame_points"):
        got = rows[entity]
        assert sorted(r["frame"] for r in got) == list(range(8)), entity
        assert sorted(r["video_time"].total_seconds() for r in got) == pytest.approx(np.arange(8) / 10.0)
    for r in rows["/world/camera"]:
        gt = export_drive.poses[r["frame"]]
        np.testing.assert_allclose(r["Transform3D:translation"][0], gt[:3, 3], atol=1e-6)
        np.testing.assert_allclose(_mat(r["Transform3D:mat3x3"][0]), gt[:3, :3], atol=1e-6)
    for r in rows["/world/camera/image/depth"]:
        fmt = r["DepthImage:format"][0]
        assert (fmt["width"], fmt["height"], r["DepthImage:meter"][0]) == (208, 64, 1.0)
        depth = np.frombuffer(bytes(r["DepthImage:buffer"][0]), np.float32).reshape(64, 208)
        np.testing.assert_array_equal(depth, export_drive.model_depth(r["frame"]))
    for r in rows["/world/camera/image/rgb"]:
        img = np.frombuffer(bytes(r["Image:buffer"][0]), np.uint8).reshape(64, 208, 3)
        assert img.std() > 5  # a real frame


def test_fused_cloud_and_path_at_the_end(recording, export_drive):
    _, s, _, rows = recording
    clouds = [r for e, rs in rows.items() if e.startswith("/world/cloud/") for r in rs]
    assert sum(len(r["Points3D:positions"]) for r in clouds) == s["cloud"]["points"] == s["rerun"]["cloud_points"]
    (path,) = rows["/world/trajectory"]
    np.testing.assert_allclose(path["LineStrips3D:strips"][0], export_drive.poses[:, :3, 3], atol=1e-5)


def test_missing_extra_is_a_one_line_error(export_drive, tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun" or name.startswith("rerun."):
            raise ImportError("No module named 'rerun'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    src, pre, dp, pp = export_drive.providers()
    with pytest.raises(DlnetError, match=r"pip install 'dlnet-cli\[rerun\]'"):
        run_reconstruct(src, pre, dp, pp, tmp_path / "out", ScaleConfig("none"),
                        ReconstructOptions(rerun=tmp_path / "run.rrd", save_frames=True))
    assert not (tmp_path / "run.rrd").exists()
    assert [p.name for p in (tmp_path / "out").iterdir()] == []  # nothing but the (empty) output folder
