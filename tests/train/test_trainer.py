"""The trainer and its loop: exact resume after an interruption, checkpoints kept, worker processes."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
import torch

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.train.checkpoints import find_checkpoint
from dlnet_cli.train.dataset import build_dataset
from dlnet_cli.train.trainer import Trainer


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    sd = {f"depth.{k}": v.clone() for k, v in trainer.depth_net.state_dict().items()}
    sd.update({f"pose.{k}": v.clone() for k, v in trainer.pose_net.state_dict().items()})
    return sd


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


@pytest.mark.slow
def test_interrupted_and_resumed_run_ends_with_the_same_weights(tmp_path, tiny, make_sequence):
    folder = make_sequence(tmp_path / "seq", n=8)
    mcfg = ModelConfig(**tiny)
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


@pytest.mark.slow
def test_worker_processes_give_the_same_run(tmp_path, tiny, make_sequence):
    """Spawned DataLoader workers (video decoding happens there) load exactly what the main process would."""
    folder = make_sequence(tmp_path / "seq", n=6)
    mcfg = ModelConfig(**tiny)
    tcfg = TrainConfig(batch=2, epochs=1, seed=4, max_steps=2)
    runs = []
    for workers in (0, 1):
        ds = build_dataset([folder], (64, 32), augment=True, seed=4)
        tr = Trainer(mcfg, tcfg, ds, tmp_path / f"w{workers}", workers=workers)
        assert tr.fit().step == 2
        runs.append(_weights(tr))
    assert _max_diff(*runs) == 0.0


@pytest.mark.slow
def test_fit_stops_its_worker_processes(tmp_path, tiny, make_sequence):
    """fit leaves no DataLoader worker alive, whether it returns or raises (workers ignore SIGTERM, so one left
    alive keeps the program from exiting: see dlnet_cli.train.loader)."""
    import multiprocessing

    folder = make_sequence(tmp_path / "seq", n=6)
    tcfg = TrainConfig(batch=2, epochs=3, seed=4, max_steps=3)
    before = set(multiprocessing.active_children())
    workers: set = set()

    def note_workers(trainer, rec):
        workers.update(set(multiprocessing.active_children()) - before)

    def crash(trainer, rec):
        note_workers(trainer, rec)
        raise RuntimeError("boom")

    tr = Trainer(ModelConfig(**tiny), tcfg, build_dataset([folder], (64, 32), seed=4), tmp_path / "run", workers=2)
    assert tr.fit(on_step=note_workers).step == 3  # over an epoch boundary: the same persistent workers
    assert len(workers) == 2 and not any(w.is_alive() for w in workers)
    tr = Trainer(ModelConfig(**tiny), tcfg, build_dataset([folder], (64, 32), seed=4), tmp_path / "run2", workers=1)
    with pytest.raises(RuntimeError, match="boom"):
        tr.fit(on_step=crash)
    assert len(workers) == 3 and not any(w.is_alive() for w in workers)
