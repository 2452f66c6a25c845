"""``dlnet eval depth`` scores exactly what ``dlnet depth`` writes: the same crop, resize and uncrop (pixels outside
the crop, written as 0, are left out), on a synthetic drive whose aspect (208x96) differs from the model's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.evaluate.depth import resize_depth
from dlnet_cli.evaluate.depth_metrics import DEPTH_METRICS, DepthAccumulator, evaluate_depth_frame

runner = CliRunner()


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from dlnet_cli.synth import render_drive

    return render_drive(tmp_path_factory.mktemp("drive"), frames=3, seed=1000, size=(208, 96), progress=False)


@pytest.fixture(scope="module")
def depth_npy(drive: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``.npy`` files of ``dlnet depth FRAMES --format npy`` (bundled weights)."""
    out = tmp_path_factory.mktemp("depth")
    res = runner.invoke(app, ["depth", str(drive / "frames"), "-o", str(out), "--format", "npy"])
    assert res.exit_code == 0, res.output
    return out / "npy"


def _score_npy(npy: Path, gt: Path, protocol: str, median_scaling: bool) -> dict:
    """The reference: the evaluation's own metric functions on dlnet depth's files; 0 (outside the crop) = no
    prediction, left out by zeroing the ground truth there."""
    acc = DepthAccumulator(median_scaling=median_scaling)
    files = sorted(npy.glob("*.npy"))
    assert len(files) == 3
    for f in files:
        pred = np.load(f)
        g = np.load(gt / f.name)
        assert pred.shape == g.shape == (96, 208) and (pred == 0).any()  # 0 outside the 208x64 crop
        acc.add(f.stem, evaluate_depth_frame(np.where(pred > 0, g, 0.0), pred, protocol,
                                             median_scaling=median_scaling))
    return acc.summary()


@pytest.mark.parametrize(("protocol", "median"), [("eigen", True), ("none", False)])
def test_eval_scores_what_depth_writes(drive: Path, depth_npy: Path, protocol: str, median: bool) -> None:
    gt = drive / "gt" / "depth"
    args = ["eval", "depth", "--images", str(drive / "frames"), "--gt", str(gt), "--json", "--protocol", protocol]
    res = runner.invoke(app, args + ([] if median else ["--no-median-scaling"]))
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    ref = _score_npy(depth_npy, gt, protocol, median)
    assert out["frames"] == 3
    for k in DEPTH_METRICS:
        assert out[k] == pytest.approx(ref[k], rel=1e-6, abs=1e-6), k
    if median:
        assert out["ratio_median"] == pytest.approx(ref["ratio_median"], rel=1e-6)


def test_resize_depth_inverse_bilinear() -> None:
    d = np.full((8, 20), 4.0, np.float32)
    up = resize_depth(d, (40, 16))
    assert up.shape == (16, 40) and np.allclose(up, 4.0)
    d[:, :10] = 2.0
    up = resize_depth(d, (40, 16))
    assert up.min() == pytest.approx(2.0) and up.max() == pytest.approx(4.0)
    assert 1 / up[0, 20] == pytest.approx(0.5 * (1 / 2 + 1 / 4), rel=0.2)  # blended in disparity
