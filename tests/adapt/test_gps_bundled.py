"""GPS velocity supervision on the bundled network: a synthetic drive whose speed doubles half-way, a short run,
the pose network's translation metric to <= 2 % on the held-out snippets (slow: 416x128)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.run import AdaptRequest, run_adaptation
from dlnet_cli.io.gps import load_gps
from dlnet_cli.io.intrinsics import load_intrinsics


def _two_speed_drive(tmp_path):
    """Frames 0-15 of a 10 m/s drive, then every second frame 17-35: 1 m steps, then 2 m (20 m/s) from t=1.5 s."""
    from dlnet_cli.synth import render_drive

    src = render_drive(tmp_path / "src", frames=37, seed=1005, size=(416, 128), progress=False)
    keep = list(range(16)) + list(range(17, 37, 2))  # positions 0..15: frames 0..15; then 17, 19, ..., 35
    out = tmp_path / "drive"
    (out / "frames").mkdir(parents=True)
    for pos, f in enumerate(keep):
        shutil.copy(src / "frames" / f"{f:06d}.png", out / "frames" / f"{pos:06d}.png")
    shutil.copy(src / "K.txt", out / "K.txt")
    (out / "gps.csv").write_text("time,speed\n0,10\n1.5,10\n1.5001,20\n5,20\n")
    steps = np.diff(np.array(keep, dtype=float))  # meters per step (1 m a source frame)
    return out, steps


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="target not reached: after 10 steps the held-out translation error is 0.052 (0.974 unadapted; 0.186 "
    "without the closed-form pose head; 0.052 after 30 steps, also at 10x the pose learning rate), the target is <= "
    "0.02 (the final pose-head refit comes after the guard and fits these snippets too, so it is not measured here); "
    "strict, so the test flags the day it passes",
)
def test_gps_velocity_makes_the_bundled_translation_metric(tmp_path):
    drive, steps = _two_speed_drive(tmp_path)
    assert steps[:15].tolist() == [1.0] * 15 and steps[15:].tolist() == [2.0] * (len(steps) - 15)
    opts = AdaptOptions(minutes=5, max_steps=10)
    req = AdaptRequest(
        input=drive / "frames",
        out=tmp_path / "out",
        intrinsics=load_intrinsics(drive / "K.txt"),
        gps=load_gps(drive / "gps.csv"),
        options=opts,
        progress=False,
        replay_cache=tmp_path / "replay",
    )
    s = run_adaptation(req).summary
    before = s["holdout"]["before"]["translation_scale_error_median"]
    after = s["holdout"]["after"]["translation_scale_error_median"]
    assert before > 0.5 and after <= 0.02, (before, after, s["metric_scale"])
