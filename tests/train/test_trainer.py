"""Training: exact resume after an interruption, checkpoints, the CLI, DDP on CPU (gloo)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.train.checkpoints import find_checkpoint, load_optimizer_state, optimizer_state, rng_state, set_rng_state
from dlnet_cli.train.dataset import build_dataset
from dlnet_cli.train.distributed import DistInfo, EpochSampler, init_distributed
from dlnet_cli.train.trainer import Trainer

TINY = {"height": 32, "width": 64, "c": 2.0, "heads": 4, "linformer_k": 8}
TINY_OPTS = ["--size", "64x32", "--model-opt", "c=2", "--model-opt", "heads=4", "--model-opt", "linformer_k=8"]
K_TEXT = "40 0 47.5\n0 40 31.5\n0 0 1\n"


def _folder(path: Path, n: int = 8, w: int = 96, h: int = 64, seed: int = 0) -> Path:
    """A textured image sequence (a panning random texture) with a K.txt."""
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((h, w + 4 * n, 3)) * 255).astype(np.uint8), (5, 5), 0)
    for i in range(n):
        cv2.imwrite(str(path / f"{i:06d}.png"), base[:, 2 * i : 2 * i + w])
    (path / "K.txt").write_text(K_TEXT)
    return path


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    sd = {f"depth.{k}": v.clone() for k, v in trainer.depth_net.state_dict().items()}
    sd.update({f"pose.{k}": v.clone() for k, v in trainer.pose_net.state_dict().items()})
    return sd


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


@pytest.mark.slow
def test_interrupted_and_resumed_run_ends_with_the_same_weights(tmp_path):
    folder = _folder(tmp_path / "seq", n=8)
    mcfg = ModelConfig(**TINY)
    tcfg = TrainConfig(batch=2, epochs=3, lr=1e-3, lr_step_epochs=1, lr_gamma=0.5, seed=3, checkpoint_every=2)

    def make(out: Path) -> Trainer:
        ds = build_dataset([folder], (64, 32), augment=True, seed=tcfg.seed)
        return Trainer(mcfg, tcfg, ds, out, workers=0)

    ref = make(tmp_path / "ref")
    assert ref.steps_per_epoch == 3
    res = ref.fit()
    assert res.reason == "finished" and res.step == 9 and res.epoch == 3
    w_ref = _weights(ref)

    # run 1: Ctrl-C (a real SIGINT) during step 4 -> the step completes, a checkpoint is written, fit returns
    def sigint_at_4(tr, rec):
        if tr.step == 4:
            os.kill(os.getpid(), signal.SIGINT)

    out = tmp_path / "run"
    t1 = make(out)
    r1 = t1.fit(on_step=sigint_at_4)
    assert r1.reason == "SIGINT" and r1.step == 4 and r1.checkpoint.name == "step-00000004"

    # run 2: resumed, then killed hard in step 7 (no checkpoint written after the one of step 6)
    class Killed(Exception):
        pass

    def crash_at_7(tr, rec):
        if tr.step == 7:
            raise Killed

    t2 = make(out)
    t2.load_checkpoint(find_checkpoint(out))
    assert (t2.step, t2.epoch, t2.batch_in_epoch) == (4, 1, 1)
    with pytest.raises(Killed):
        t2.fit(on_step=crash_at_7)
    assert find_checkpoint(out).name == "step-00000006"

    # run 3: resumed from step 6, runs to the end
    t3 = make(out)
    t3.load_checkpoint(find_checkpoint(out))
    r3 = t3.fit()
    assert r3.reason == "finished" and r3.step == 9
    assert _max_diff(_weights(t3), w_ref) <= 1e-6
    assert t3.optimizer.param_groups[0]["lr"] == pytest.approx(ref.optimizer.param_groups[0]["lr"])
    # the log holds every step exactly once, in order
    steps = [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines()]
    assert [s for s in steps] == list(range(1, 10))
    # the weights file of the run is loadable by every other command
    from dlnet_cli.models.weights import load_weights

    loaded = load_weights(out / "weights.safetensors")
    assert loaded.cfg == mcfg and loaded.pose_net is not None
    assert json.loads(loaded.metadata["train_config"])["lr"] == 1e-3
    assert "automask" in loaded.metadata["loss_terms"] and "3dgs_normal" in loaded.metadata["loss_terms"]
    state = json.loads((find_checkpoint(out) / "state.json").read_text())
    assert state["step"] == 9 and state["loss_terms"][:2] == ["photometric_l1", "ssim"]
    assert len(list((out / "checkpoints").glob("step-*"))) == 2  # only the last two are kept
    assert (out / "loss.png").stat().st_size > 1000


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _dlnet(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "dlnet_cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=300)


@pytest.mark.slow
def test_cli_train_resume_and_errors(tmp_path):
    from typer.testing import CliRunner

    import dlnet_cli.synth as synth
    from dlnet_cli.cli.app import app

    drive = synth.render_drive(tmp_path / "drive", frames=5, seed=11, size=(128, 48), progress=False)
    val = synth.render_drive(tmp_path / "val", frames=4, seed=12, size=(128, 48), progress=False)
    out = tmp_path / "run"
    runner = CliRunner()
    args = ["train", str(drive), "--val", str(val), "--out", str(out), *TINY_OPTS, "--batch", "1", "--workers", "0",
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

    before = {p: _sha(p) for p in out.rglob("*") if p.is_file()}
    # resume with another recipe / model: one line, exit 2, nothing touched
    for extra in (["--lr", "0.1"], ["--variant", "CC"]):
        p = _dlnet("train", str(drive), "--resume", str(out), "--max-steps", "4", "--workers", "0", *extra,
                   cwd=tmp_path)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dlnet: error:") and "--resume" in lines[0], p.stderr
    # a new run into a folder that holds one
    p = _dlnet("train", str(drive), "--out", str(out), *TINY_OPTS, "--workers", "0", cwd=tmp_path)
    assert p.returncode == 2 and "already holds a training run" in p.stderr
    assert {p: _sha(p) for p in out.rglob("*") if p.is_file()} == before

    # bad data: fewer than 3 frames; missing intrinsics
    short = tmp_path / "short"
    _folder(short, n=2)
    p = _dlnet("train", str(short), "--out", str(tmp_path / "x"), *TINY_OPTS, cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "3" in p.stderr
    (short / "K.txt").unlink()
    _folder(tmp_path / "nok", n=4)
    (tmp_path / "nok" / "K.txt").unlink()
    p = _dlnet("train", str(tmp_path / "nok"), "--out", str(tmp_path / "x"), *TINY_OPTS, cwd=tmp_path)
    assert p.returncode == 2 and "intrinsics" in p.stderr
    assert not (tmp_path / "x").exists()


def _ddp_worker(rank: int, world: int, port: int, folder: str, out: str, result_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from safetensors.torch import save_file

    info = init_distributed()
    assert info.world_size == world and info.rank == rank
    ds = build_dataset([folder], (64, 32), augment=True, seed=1)
    tr = Trainer(ModelConfig(**TINY), TrainConfig(batch=2, epochs=1, max_steps=2, seed=1), ds, out,
                          info=info, device="cpu")
    res = tr.fit()
    save_file({k: v.contiguous() for k, v in _weights(tr).items()}, os.path.join(result_dir, f"rank{rank}.safetensors"))
    with open(os.path.join(result_dir, f"rank{rank}.json"), "w") as f:
        json.dump({"step": res.step, "local_batch": tr.local_batch}, f)
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_processes_gloo_identical_weights(tmp_path):
    import socket

    import torch.multiprocessing as mp
    from safetensors.torch import load_file

    folder = _folder(tmp_path / "seq", n=8)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    mp.start_processes(_ddp_worker, args=(2, port, str(folder), str(out), str(tmp_path)), nprocs=2, join=True,
                       start_method="spawn")
    w0 = load_file(str(tmp_path / "rank0.safetensors"))
    w1 = load_file(str(tmp_path / "rank1.safetensors"))
    assert _max_diff(w0, w1) == 0.0
    init = Trainer(ModelConfig(**TINY), TrainConfig(batch=2, seed=1),
                            build_dataset([folder], (64, 32), seed=1), tmp_path / "unused")
    assert _max_diff(w0, _weights(init)) > 0  # they did train
    for r in (0, 1):
        meta = json.loads((tmp_path / f"rank{r}.json").read_text())
        assert meta == {"step": 2, "local_batch": 1}
    # rank 0 alone wrote the run
    assert find_checkpoint(out).name == "step-00000002"
    assert json.loads((out / "run.json").read_text())["world_size"] == 2


def test_sampler_order_depends_on_seed_and_epoch_only(tmp_path):
    ds = build_dataset([_folder(tmp_path / "seq", n=10)], (64, 32), augment=False)
    s = EpochSampler(ds, DistInfo(), seed=5, batch=3)
    assert s.batches_per_epoch == 2
    s.set_epoch(1)
    full = list(s)
    s.start_batch = 1
    assert list(s) == full[3:] and len(s) == 3
    s2 = EpochSampler(ds, DistInfo(), seed=5, batch=3)
    s2.set_epoch(1)
    assert list(s2) == full
    s2.set_epoch(2)
    assert list(s2) != full and all(e == 2 for e, _ in s2)
    # two ranks: disjoint shards of the same permutation
    a = EpochSampler(ds, DistInfo(0, 2), seed=5, batch=2)
    b = EpochSampler(ds, DistInfo(1, 2), seed=5, batch=2)
    ia, ib = [i for _, i in a], [i for _, i in b]
    assert len(ia) == len(ib) == 4 and not set(ia) & set(ib)


def test_state_roundtrip_without_pickles():
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=0.01)
    net(torch.rand(4, 3)).sum().backward()
    opt.step()
    t, m = optimizer_state(opt)
    json.dumps(m)
    opt2 = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), lr=0.5)
    load_optimizer_state(opt2, t, m)
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"][0]["lr"] == s2["param_groups"][0]["lr"] == 0.01
    for k in s1["state"]:
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(s1["state"][k][key], s2["state"][k][key])
    torch.manual_seed(1)
    np.random.seed(2)
    rt, rm = rng_state()
    json.dumps(rm)
    a = (torch.rand(3), np.random.rand(3))
    set_rng_state(rt, rm)
    b = (torch.rand(3), np.random.rand(3))
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.slow
def test_worker_processes_give_the_same_run(tmp_path):
    """Spawned DataLoader workers (video decoding happens there) load exactly what the main process would."""
    folder = _folder(tmp_path / "seq", n=6)
    mcfg = ModelConfig(**TINY)
    tcfg = TrainConfig(batch=2, epochs=1, seed=4, max_steps=2)
    runs = []
    for workers in (0, 1):
        ds = build_dataset([folder], (64, 32), augment=True, seed=4)
        tr = Trainer(mcfg, tcfg, ds, tmp_path / f"w{workers}", workers=workers)
        assert tr.fit().step == 2
        runs.append(_weights(tr))
    assert _max_diff(*runs) == 0.0


@pytest.mark.slow
def test_cli_train_init_fine_tunes_from_a_weights_file(tmp_path):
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
    cfg = ModelConfig(**TINY)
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

    p = _dlnet("train", str(drive), "--init", str(init), "--size", "128x64", "--out", str(tmp_path / "x"),
               cwd=tmp_path)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--init" in p.stderr, p.stderr
    p = _dlnet("train", str(drive), "--init", str(init), "--resume", str(out), cwd=tmp_path)
    assert p.returncode == 2 and "--init" in p.stderr, p.stderr
