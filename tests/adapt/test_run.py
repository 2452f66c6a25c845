"""Adaptation end to end on a tiny network: it lowers AbsRel on a synthetic drive, the guard reverts a diverging
run, a static camera gives nothing to adapt to, GPS makes the translation metric, bad input is one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dlnet_cli.adapt.run import AdaptRequest, run_adaptation
from dlnet_cli.errors import DlnetError
from dlnet_cli.io.gps import load_gps
from dlnet_cli.io.intrinsics import load_intrinsics


def _request(adapt_data, out, opts, replay_cache, **kw) -> AdaptRequest:
    drive = adapt_data["drive"]
    kw.setdefault("input", drive / "frames")
    kw.setdefault("weights", adapt_data["w0"])
    return AdaptRequest(
        out=out,
        intrinsics=load_intrinsics(drive / "K.txt"),
        options=opts,
        progress=False,
        replay_cache=replay_cache,
        **kw,
    )


@pytest.fixture(scope="module")
def adapted(adapt_data, tmp_path_factory):
    """One 30-step adaptation of the random-init tiny network to the drive (shared by the tests below)."""
    from dlnet_cli.adapt.options import AdaptOptions

    opts = AdaptOptions(
        minutes=5,
        max_steps=30,
        lr=1e-3,
        warmup_steps=0,  # 30 steps at a high rate: no ramp
        replay_frames=10,
        replay_seeds=(101, 202),
        replay_speeds=(6.0, 12.0),
    )
    out = tmp_path_factory.mktemp("adapted")
    cache = tmp_path_factory.getbasetemp() / "replay-cache"
    return run_adaptation(_request(adapt_data, out, opts, cache)), out


def test_adaptation_lowers_abs_rel_on_a_synthetic_drive(adapt_data, adapted, absrel):
    res, out = adapted
    before, after = absrel(adapt_data["w0"], adapt_data["drive"]), absrel(res.weights, adapt_data["drive"])
    assert res.kept and after < 0.75 * before, (before, after)
    run = json.loads((out / "run.json").read_text())
    assert run["loop"]["steps"] == 30 and run["loop"]["stop_reason"] == "max_steps"
    assert run["loop"]["samples"] == 30 * 6 and run["loop"]["samples_per_s"] > 0
    sn = run["snippets"]
    assert sn["candidates"] == 22 and sn["train"] + sn["holdout"] + sn["excluded_beside_holdout"] == 22
    assert sn["holdout"] == 3 and sn["skipped"] == 0
    g = run["guard"]
    assert g["kept"] and g["holdout_error_after"] < g["holdout_error_before"] == run["loss"]["holdout_before"]
    pn = run["pose_network"]  # the pose network judged apart: the guard's error is the chosen one's
    assert g["holdout_error_after"] == min(pn["adapted_error"], pn["start_error"])
    assert pn["pose_network"] == ("adapted" if pn["adapted_error"] <= pn["start_error"] else "start")
    assert run["replay"]["stored_in"] == "user cache folder" and len(run["replay"]["drives"]) == 2
    tracks = run["sparse_depth"]  # the drive's feature tracks triangulated for every training snippet
    assert tracks["snippets"] == sn["train"] and tracks["with_points"] > 0 and tracks["median_points"] > 0
    assert tracks["weight"] == 0.05 and "sparse_depth" in json.loads((out / "log.jsonl").read_text().splitlines()[0])
    assert len((out / "log.jsonl").read_text().splitlines()) == 30 and (out / "loss.png").is_file()


def test_the_guard_reverts_a_diverging_adaptation(adapt_data, adapted, fast_opts, replay_cache, tmp_path):
    start = adapted[0].weights
    opts = fast_opts.replace(lr=0.5, max_steps=10)  # a learning rate that destroys the networks
    res = run_adaptation(_request(adapt_data, tmp_path, opts, replay_cache, weights=start, keep_rejected=True))
    assert not res.kept and "REVERTED" in res.line()
    assert (tmp_path / "weights.safetensors").read_bytes() == start.read_bytes()  # the starting weights, as they were
    assert (tmp_path / "rejected.safetensors").read_bytes() != start.read_bytes()  # what the guard rejected
    g = json.loads((tmp_path / "run.json").read_text())["guard"]
    assert g["decision"] == "reverted to the starting weights"
    worse_photo = g["holdout_error_after"] >= g["holdout_error_before"]
    forgot = g["synthetic_abs_rel_after"] > 1.25 * g["synthetic_abs_rel_before"]
    assert worse_photo or forgot or "failed" in g["reason"], g


def test_a_static_camera_gives_nothing_to_adapt_to(adapt_data, fast_opts, replay_cache, tmp_path):
    res = run_adaptation(_request(adapt_data, tmp_path, fast_opts, replay_cache, input=adapt_data["static"]))
    assert not res.kept and "too few" in res.summary["guard"]["reason"]
    assert res.summary["snippets"]["skipped_by_reason"] == {"static": 10} and res.summary["loop"] is None
    assert (tmp_path / "weights.safetensors").read_bytes() == adapt_data["w0"].read_bytes()


def test_gps_scales_the_networks_to_meters(adapt_data, fast_opts, replay_cache, tmp_path):
    gps = load_gps(adapt_data["drive"] / "gps.csv")  # 10 m/s at 10 fps: 1 m a step
    opts = fast_opts.replace(max_steps=3, lr=1e-4, pose_geometry=0.0)  # the GPS scale alone
    res = run_adaptation(_request(adapt_data, tmp_path, opts, replay_cache, gps=gps))
    s = res.summary
    assert s["snippets"]["motion_test"] == "gps" and s["snippets"]["skipped"] == 0
    factor = s["metric_scale"]["factor"]
    assert factor > 10 and s["metric_scale"]["min_depth"] == pytest.approx(0.1 * factor)
    err_before = s["holdout"]["before"]["translation_scale_error_median"]
    err_after = s["holdout"]["after"]["translation_scale_error_median"]
    assert err_before > 0.9 and err_after < 0.5, (err_before, err_after)  # a random-init net: see the slow test
    logged = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert all("velocity" in r for r in logged)
    if res.kept:  # the adapted file carries the metric depth mapping
        from dlnet_cli.models.weights import load_weights

        assert load_weights(res.weights).cfg.min_depth == pytest.approx(0.1 * factor)


def test_two_frames_are_a_one_line_error(adapt_data, fast_opts, tmp_path):
    with pytest.raises(DlnetError, match="at least 3 frames") as exc:
        run_adaptation(_request(adapt_data, tmp_path / "out", fast_opts, None, input=adapt_data["two"]))
    assert "\n" not in str(exc.value) and not (tmp_path / "out").exists()


def test_replay_drives_are_cached(adapt_data, adapted, replay_cache):
    from dlnet_cli.adapt.replay import drive_name

    run = adapted[0].summary
    folders = [p for p in run["replay"]["drives"]]
    assert [p.rsplit("/", 1)[1] for p in folders] == [
        drive_name(101, 6.0, 10, (64, 32)),
        drive_name(202, 12.0, 10, (64, 32)),
    ]
    depth = np.load(f"{folders[0]}/gt/depth/000000.npy")
    assert depth.shape == (32, 64) and depth.max() > 0


def test_proven_lengths_need_a_kept_refit_or_an_agreeing_network_without_gps(tmp_path):
    from dlnet_cli.adapt.run import AdaptResult

    def res(guard_kept: bool = True, gps=None, used: int = 30, **refit) -> AdaptResult:
        summary = {"gps": gps, "pose_refit": {"step_lengths": {"ratios_used": used}, **refit}}
        return AdaptResult(tmp_path / "w", guard_kept, summary)

    assert res(kept=True).proven_lengths
    assert res(kept=False, fitted=False, agrees=True).proven_lengths  # within the proven lengths' accuracy
    assert not res(kept=False, fitted=True).proven_lengths  # refit undone: the photometric error rose
    assert not res(kept=True, used=0).proven_lengths  # no ratio: the network's own lengths
    assert not res(kept=True, gps={"path": "g.csv"}).proven_lengths  # GPS sets the scale per step
    assert not res(guard_kept=False, kept=True).proven_lengths  # the guard reverted the adaptation
