"""Checkpoint state without pickles: optimizer and RNG states round-trip through tensors + JSON."""

from __future__ import annotations

import json

import numpy as np
import torch

from dlnet_cli.train.checkpoints import load_optimizer_state, optimizer_state, rng_state, set_rng_state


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
