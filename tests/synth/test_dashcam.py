"""synth v2 dashcam artefacts: hood, overlay, letterbox fixed to the camera and in gt/static; the reflection
semi-transparent (the scene moves through it) and not in gt/static; everything else of the drive unchanged."""

from __future__ import annotations

import json

import cv2
import numpy as np
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.synth import SynthDrive
from dlnet_cli.synth.dashcam import DashcamSpec
from dlnet_cli.synth.spec import WorldSpec

SIZE = (208, 64)


def _frames(dash: DashcamSpec, n: int = 12, fps: float = 10.0) -> tuple[list, SynthDrive]:
    d = SynthDrive(seed=2, frames=n, fps=fps, size=SIZE, spec=WorldSpec(dashcam=dash))
    return [d.render_frame(i) for i in range(n)], d


def test_static_artefacts_are_fixed_and_in_gt_static():
    plain, _ = _frames(DashcamSpec())
    frames, d = _frames(DashcamSpec(hood=True, overlay=True, letterbox=True))
    static = frames[0].static
    assert plain[0].static is None and static is not None and 0.2 < static.mean() < 0.5
    x0, y0, x1, y1 = d.dashcam.box
    box = np.zeros_like(static)
    box[y0:y1, x0:x1] = True
    bar = d.dashcam.bar
    assert bar >= 4 and static[:bar].all() and static[-bar:].all() and box[static].sum() == box.sum()
    for k, a in enumerate(frames[1:], 1):
        assert (a.rgb[:bar] == 0).all() and (a.rgb[-bar:] == 0).all()  # constant black bars
        hood = d.dashcam.hood_mask & ~box
        np.testing.assert_array_equal(a.rgb[hood], frames[0].rgb[hood])  # the hood does not move (clean sensor)
        np.testing.assert_array_equal(a.rgb[~static], plain[k].rgb[~static])  # the scene untouched
        np.testing.assert_array_equal(a.depth, plain[k].depth)  # ground truth of the world as is
    assert not np.array_equal(frames[0].rgb[box], frames[10].rgb[box])  # the timestamp changed at 1 s
    assert np.array_equal(frames[0].rgb[box], frames[9].rgb[box])  # ... and not before


def test_reflection_is_semi_transparent_and_not_static():
    plain, _ = _frames(DashcamSpec(), n=3)
    frames, d = _frames(DashcamSpec(reflection=True), n=3)
    assert frames[0].static is not None and not frames[0].static.any()
    diff = np.abs(frames[0].rgb.astype(int) - plain[0].rgb.astype(int)).mean(-1)
    assert diff[: SIZE[1] // 2].mean() > 3.0 and diff[-4:].max() == 0  # on the windshield, not the lower edge
    # the scene stays visible through it: frame-to-frame changes survive at >= 70 %
    moved_plain = np.abs(plain[2].rgb.astype(int) - plain[0].rgb.astype(int)).mean()
    moved = np.abs(frames[2].rgb.astype(int) - frames[0].rgb.astype(int)).mean()
    assert moved > 0.7 * moved_plain


def test_cli_writes_gt_static_and_meta(tmp_path):
    out = tmp_path / "d"
    r = CliRunner().invoke(app, ["synth", str(out), "--frames", "3", "--size", "208x64", "--scene", "street",
                                 "--hood", "--letterbox", "--reflection"])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "meta.json").read_text())
    assert meta["dashcam"]["hood"] and meta["dashcam"]["reflection"] and not meta["dashcam"]["overlay"]
    assert meta["spec"]["dashcam"]["letterbox"] is True
    m = cv2.imread(str(out / "gt" / "static" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert m.shape == (64, 208) and set(np.unique(m)) == {0, 255}
    assert abs((m > 0).mean() - meta["dashcam"]["static_share"]) < 1e-9
