"""``dlnet train --frozen-mask --sparse-depth W`` (train/video_priors.py): the real clips' maps are computed once
from the starting networks and cached in the run; a chunked run equals one run of the same steps; bad data fails
before training starts."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.train.video_priors import CACHE

PRIOR_OPTS = ["--frozen-mask", "--sparse-depth", "0.05", "--batch", "2", "--workers", "0", "--quiet", "--seed", "4"]


@pytest.fixture
def clips(tmp_path, make_sequence):
    """Two real-looking clips of different sizes and K (no GT) and a synthetic drive with GT depth."""
    import dlnet_cli.synth as synth

    a = make_sequence(tmp_path / "clip_a", n=8, w=96, h=64, seed=1)
    b = make_sequence(tmp_path / "clip_b", n=7, w=128, h=80, seed=2)
    (b / "K.txt").write_text("52 0 63.5\n0 52 39.5\n0 0 1\n")
    drive = synth.render_drive(tmp_path / "drive", frames=5, seed=13, size=(128, 48), progress=False)
    return [str(a), str(b), str(drive)]


def _train(args: list[str]) -> None:
    r = CliRunner().invoke(app, ["train", *args])
    assert r.exit_code == 0, r.output


def _weights(run) -> dict[str, torch.Tensor]:
    return load_file(run / "weights.safetensors")


@pytest.mark.slow
def test_priors_cached_once_and_a_chunked_run_is_exact(tmp_path, clips, tiny_opts):
    one, two = tmp_path / "one", tmp_path / "two"
    _train([*clips, "--out", str(one), *tiny_opts, *PRIOR_OPTS, "--max-steps", "3"])
    with np.load(one / CACHE) as z:
        n = int(z["n_snippets"])
        masked, sparse = z["loss_mask.index"].tolist(), z["sparse_depth.index"].tolist()
        assert z["loss_mask.maps"].shape[1:] == (32, 64) and z["loss_mask.maps"].dtype == np.uint8
    assert n == 6 + 5 + 3  # 8 + 7 frames of the clips, 5 of the drive: snippets of 3
    assert masked == sparse == list(range(11))  # the clips' snippets only: the synthetic drive has GT
    log = (one / "log.jsonl").read_text()
    assert '"sparse_depth"' in log  # the loss term is trained on
    # the same 3 steps in two chunks: the cache is reused (not made again from the trained networks), same weights
    _train([*clips, "--out", str(two), *tiny_opts, *PRIOR_OPTS, "--max-steps", "1"])
    cached = (two / CACHE).read_bytes()
    _train(["--resume", str(two), "--max-steps", "3", "--workers", "0", "--quiet"])
    assert (two / CACHE).read_bytes() == cached
    a, b = _weights(one), _weights(two)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_without_the_cache_is_a_clear_error(tmp_path, clips, tiny_opts):
    run = tmp_path / "run"
    _train([clips[0], "--out", str(run), *tiny_opts, "--frozen-mask", "--batch", "2", "--workers", "0", "--quiet",
            "--max-steps", "1"])
    (run / CACHE).unlink()
    r = CliRunner().invoke(app, ["train", "--resume", str(run), "--max-steps", "2", "--workers", "0", "--quiet"])
    assert r.exit_code != 0 and "priors.npz is missing" in str(r.exception)


def test_warm_start_from_a_committed_candidate(tmp_path, clips, tiny_opts):
    """A fresh machine: a new run from the last committed (fp16) candidate starts from its networks."""
    from dlnet_cli.models.weights import load_weights

    run = tmp_path / "run"
    _train([clips[0], "--out", str(run), *tiny_opts, "--batch", "2", "--workers", "0", "--quiet", "--max-steps", "1"])
    cand = tmp_path / "candidate.safetensors"
    import subprocess
    import sys
    from pathlib import Path

    cast = Path(__file__).resolve().parents[2] / "scripts" / "cast_weights.py"
    subprocess.run([sys.executable, str(cast), str(run / "weights.safetensors"), str(cand), "float16", "test"],
                   check=True)
    warm = tmp_path / "warm"
    _train([clips[0], "--init", str(cand), "--out", str(warm), "--batch", "2", "--workers", "0", "--quiet",
            "--max-steps", "1", "--lr", "1e-12"])
    start = load_weights(cand)
    end = load_weights(warm / "weights.safetensors")
    for k, v in start.depth_net.state_dict().items():
        assert torch.allclose(v, end.depth_net.state_dict()[k], atol=1e-6), k


@pytest.mark.parametrize("case", ["no_k", "other_resolution", "unreadable"])
def test_bad_clips_fail_before_training(tmp_path, clips, tiny_opts, case):
    bad = tmp_path / "bad"
    if case == "no_k":
        shutil.copytree(clips[0], bad)
        (bad / "K.txt").unlink()
        expect = "no intrinsics"
    elif case == "other_resolution":  # the K of a 1242x375 camera beside 96x64 frames
        shutil.copytree(clips[0], bad)
        (bad / "K.txt").write_text("721.5 0 609.6\n0 721.5 172.9\n0 0 1\n")
        expect = "principal point"
    else:
        bad.mkdir()
        (bad / "video.mp4").write_bytes(b"not a video at all")
        (bad / "K.txt").write_text("40 0 47.5\n0 40 31.5\n0 0 1\n")
        bad = bad / "video.mp4"
        expect = "video"
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", clips[0], str(bad), "--out", str(out), *tiny_opts, *PRIOR_OPTS,
                                 "--max-steps", "1"])
    assert r.exit_code != 0 and expect in str(r.exception).lower()
    assert not (out / CACHE).exists() and not (out / "weights.safetensors").exists()
