"""``dlnet train`` end to end (``train/run.py`` and ``cli/train.py``): new runs, ``--resume``, ``--init``, one-line
errors, and a run that stops (Ctrl-C) or ends with DataLoader worker processes alive."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from dlnet_cli.train.checkpoints import find_checkpoint


def _state(run: Path) -> dict:
    return json.loads((find_checkpoint(run) / "state.json").read_text())


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_cli_train_resume_and_errors(tmp_path, tiny_opts, make_sequence, run_dlnet):
    from typer.testing import CliRunner

    import dlnet_cli.synth as synth
    from dlnet_cli.cli.app import app

    drive = synth.render_drive(tmp_path / "drive", frames=5, seed=11, size=(128, 48), progress=False)
    val = synth.render_drive(tmp_path / "val", frames=4, seed=12, size=(128, 48), progress=False)
    out = tmp_path / "run"
    runner = CliRunner()
    args = ["train", str(drive), "--val", str(val), "--out", str(out), *tiny_opts, "--batch", "1", "--workers", "0",
            "--max-steps", "2", "--depth-supervision", "0.5", "--quiet"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    for name in ("weights.safetensors", "log.jsonl", "loss.png", "run.json"):
        assert (out / name).is_file(), name
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert "val" in log[0] and log[0]["step"] == 0  # the "before" validation
    assert [r["step"] for r in log if "loss" in r] == [1, 2] and all("silog" in r for r in log if "loss" in r)
    state = json.loads((find_checkpoint(out) / "state.json").read_text())
    assert "depth_supervision_silog" in state["loss_terms"] and state["train_config"]["depth_supervision"] == 0.5

    # resume with a later stop: continues at step 2 with the checkpoint's config
    r = runner.invoke(app, ["train", str(drive), "--val", str(val), "--resume", str(out), "--max-steps", "3",
                            "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    assert json.loads((find_checkpoint(out) / "state.json").read_text())["step"] == 3

    # resume without DATA (from another folder): the run's recorded data, absolute paths; same weights as with DATA
    assert _state(out)["data"]["paths"] == [str(drive.resolve())]
    assert _state(out)["data"]["val"]["paths"] == [str(val.resolve())]
    twin = tmp_path / "twin"
    shutil.copytree(out, twin)
    r = runner.invoke(app, ["train", str(drive), "--resume", str(out), "--max-steps", "4", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    p = run_dlnet("train", "--resume", str(twin), "--max-steps", "4", "--workers", "0", "--quiet", cwd=elsewhere)
    assert p.returncode == 0, p.stderr
    assert _state(twin)["step"] == 4 and "val" in json.loads((twin / "run.json").read_text())["data"]
    a, b = load_file(out / "weights.safetensors"), load_file(twin / "weights.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    before = {p: _sha(p) for p in out.rglob("*") if p.is_file()}
    # resume with another recipe / model: one line, exit 2, nothing touched
    for extra in (["--lr", "0.1"], ["--variant", "CC"]):
        p = run_dlnet("train", str(drive), "--resume", str(out), "--max-steps", "4", "--workers", "0", *extra,
                   cwd=tmp_path)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dlnet: error:") and "--resume" in lines[0], p.stderr
    # a new run into a folder that holds one
    p = run_dlnet("train", str(drive), "--out", str(out), *tiny_opts, "--workers", "0", cwd=tmp_path)
    assert p.returncode == 2 and "already holds a training run" in p.stderr
    assert {p: _sha(p) for p in out.rglob("*") if p.is_file()} == before

    # bad data: fewer than 3 frames; missing intrinsics
    short = tmp_path / "short"
    make_sequence(short, n=2)
    p = run_dlnet("train", str(short), "--out", str(tmp_path / "x"), *tiny_opts, cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "3" in p.stderr
    (short / "K.txt").unlink()
    make_sequence(tmp_path / "nok", n=4)
    (tmp_path / "nok" / "K.txt").unlink()
    p = run_dlnet("train", str(tmp_path / "nok"), "--out", str(tmp_path / "x"), *tiny_opts, cwd=tmp_path)
    assert p.returncode == 2 and "intrinsics" in p.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_cli_train_init_fine_tunes_from_a_weights_file(tmp_path, tiny, run_dlnet):
    """--init starts a new run from a weights file's networks (with a vanishing lr the result stays at them); a
    model option that contradicts the file, or --init with --resume, is a one-line error."""
    from safetensors.torch import load_file
    from typer.testing import CliRunner

    from dlnet_cli.cli.app import app
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    drive = render_drive(tmp_path / "drive", frames=4, seed=13, size=(128, 48), progress=False)
    cfg = ModelConfig(**tiny)
    torch.manual_seed(123)
    init = tmp_path / "init.safetensors"
    save_weights(init, cfg, build_depth_net(cfg), build_pose_net(cfg))
    out = tmp_path / "ft"
    r = CliRunner().invoke(app, ["train", str(drive), "--init", str(init), "--out", str(out), "--batch", "1",
                                 "--lr", "1e-12", "--max-steps", "1", "--workers", "0", "--quiet", "--no-augment"])
    assert r.exit_code == 0, r.output
    a, b = load_file(str(init)), load_file(str(out / "weights.safetensors"))
    assert a.keys() == b.keys()
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 1e-6
    assert json.loads((out / "run.json").read_text())["data"]["init"]["path"] == str(init)

    p = run_dlnet("train", str(drive), "--init", str(init), "--size", "128x64", "--out", str(tmp_path / "x"),
               cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--init" in p.stderr, p.stderr
    p = run_dlnet("train", str(drive), "--init", str(init), "--resume", str(out), cwd=tmp_path)
    assert p.returncode == 2 and "--init" in p.stderr, p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("collector", [True, False], ids=["gc", "no-gc"])
def test_resumed_run_with_worker_processes_exits(tmp_path, tiny_opts, run_dlnet, collector):
    """A resumed run with the default ``--workers 2`` exits after its last step: DataLoader workers (which ignore
    SIGTERM) left to the garbage collector would keep it alive after it wrote its weights and printed its last line,
    see :mod:`dlnet_cli.train.loader`. Without the collector ("no-gc") any such leak hangs every time."""
    from dlnet_cli.synth import render_drive

    drive = render_drive(tmp_path / "d", frames=6, seed=11, size=(128, 48), progress=False)
    out = tmp_path / "run"
    p = run_dlnet("train", str(drive), "--out", str(out), *tiny_opts, "--batch", "2", "--max-steps", "1", "--quiet",
                  cwd=tmp_path, timeout=120, gc=collector)
    assert p.returncode == 0, p.stderr
    # resumed mid-epoch (2 steps per epoch), over two epoch boundaries, stopped mid-epoch
    p = run_dlnet("train", str(drive), "--resume", str(out), "--max-steps", "5", "--quiet", cwd=tmp_path,
                  timeout=120, gc=collector)
    assert p.returncode == 0, p.stderr
    assert "5 steps" in p.stderr and (out / "weights.safetensors").is_file()
    assert _state(out)["step"] == 5


def _wait_for_step(log: Path, step: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before step {step}: {proc.communicate()}")
        if log.is_file() and any(json.loads(x).get("step", 0) >= step and "loss" in json.loads(x)
                                 for x in log.read_text().splitlines() if x.strip()):
            return
        time.sleep(0.2)
    pytest.fail(f"no step {step} within {timeout:g} s")


@pytest.mark.slow
def test_ctrl_c_stops_a_resumed_run_with_a_checkpoint(tmp_path, tiny_opts, run_dlnet):
    """Ctrl-C (SIGINT to the whole process group, workers included) while a resumed run trains: it finishes the
    step, writes a checkpoint and exits promptly with 130; a further ``--resume`` continues from there."""
    from dlnet_cli.synth import render_drive

    drive = render_drive(tmp_path / "d", frames=6, seed=11, size=(128, 48), progress=False)
    out = tmp_path / "run"
    p = run_dlnet("train", str(drive), "--out", str(out), *tiny_opts, "--batch", "2", "--max-steps", "1", "--quiet",
                  cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    env = dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="1000")  # COLUMNS: rich does not wrap the last line
    cmd = [sys.executable, "-m", "dlnet_cli", "train", str(drive), "--resume", str(out), "--max-steps", "100000",
           "--quiet"]
    with subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:
        try:
            _wait_for_step(out / "log.jsonl", 3, proc)
            os.killpg(proc.pid, signal.SIGINT)
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            pytest.fail("the interrupted run did not exit within 60 s")
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "stopped: SIGINT" in err and f"--resume {out}" in err, err
    stopped = _state(out)["step"]
    assert stopped >= 3
    p = run_dlnet("train", str(drive), "--resume", str(out), "--max-steps", str(stopped + 2), "--quiet",
                  cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert _state(out)["step"] == stopped + 2
    steps = [json.loads(x)["step"] for x in (out / "log.jsonl").read_text().splitlines() if "loss" in x]
    assert steps == list(range(1, stopped + 3))


def test_resume_finds_the_k_beside_a_symlinked_clip(tmp_path, tiny_opts, make_sequence, run_dlnet):
    """A clip given as a symlink, its K.txt beside the link (not beside the file it points to): the run records the
    path as given (absolute, not resolved), so ``--resume`` without DATA finds that K.txt again."""
    import cv2

    seq = make_sequence(tmp_path / "seq", n=6)
    store = tmp_path / "store"
    store.mkdir()
    writer = cv2.VideoWriter(str(store / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (96, 64))
    for png in sorted(seq.glob("*.png")):
        writer.write(cv2.imread(str(png)))
    writer.release()
    clip = tmp_path / "clip"
    clip.mkdir()
    (clip / "video.mp4").symlink_to(store / "clip.mp4")
    shutil.copy(seq / "K.txt", clip / "K.txt")
    out = tmp_path / "run"
    p = run_dlnet("train", str(clip / "video.mp4"), "--out", str(out), *tiny_opts, "--batch", "1", "--workers", "0",
                  "--max-steps", "1", "--quiet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert _state(out)["data"]["paths"] == [str(clip / "video.mp4")]
    p = run_dlnet("train", "--resume", str(out), "--max-steps", "2", "--workers", "0", "--quiet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert _state(out)["step"] == 2
