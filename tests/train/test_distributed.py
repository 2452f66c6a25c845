"""Processes and data order: the epoch sampler (a function of seed and epoch only), DDP on CPU (gloo)."""

from __future__ import annotations

import json
import os

import pytest
import torch

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.train.checkpoints import find_checkpoint
from dlnet_cli.train.dataset import build_dataset
from dlnet_cli.train.distributed import DistInfo, EpochSampler, init_distributed
from dlnet_cli.train.trainer import Trainer

# module level, not fixtures: the DDP workers are spawned processes that import this module
TINY = {"height": 32, "width": 64, "c": 2.0, "heads": 4, "linformer_k": 8}


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    sd = {f"depth.{k}": v.clone() for k, v in trainer.depth_net.state_dict().items()}
    sd.update({f"pose.{k}": v.clone() for k, v in trainer.pose_net.state_dict().items()})
    return sd


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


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
def test_ddp_two_processes_gloo_identical_weights(tmp_path, make_sequence):
    import socket

    import torch.multiprocessing as mp
    from safetensors.torch import load_file

    folder = make_sequence(tmp_path / "seq", n=8)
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


def test_sampler_order_depends_on_seed_and_epoch_only(tmp_path, make_sequence):
    ds = build_dataset([make_sequence(tmp_path / "seq", n=10)], (64, 32), augment=False)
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
