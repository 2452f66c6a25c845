"""Weights files: round trip, and every wrong file is a one-line DlnetError."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file, save_file

from dlnet_cli.config import ModelConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.models.build import build_depth_net, build_pose_net
from dlnet_cli.models.weights import default_weights_path, load_weights, save_weights

CFG = ModelConfig(height=64, width=96)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "ll.safetensors"
    depth, pose = build_depth_net(CFG).eval(), build_pose_net(CFG).eval()
    save_weights(path, CFG, depth, pose, {"trained_on": "synth", "steps": 3})
    return path, depth, pose


def _raises(path, match, **kw):
    with pytest.raises(DlnetError, match=match) as info:
        load_weights(path, **kw)
    assert "\n" not in str(info.value)


def test_round_trip(saved):
    path, depth, pose = saved
    m = load_weights(path, expect=ModelConfig(height=64, width=96))
    assert m.cfg == CFG
    assert m.metadata == {"trained_on": "synth", "steps": "3"}
    assert len(m.sha256) == 64
    assert not m.depth_net.training
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(m.depth_net(x)[0], depth(x)[0])
        s = torch.rand(1, 9, 64, 96)
        assert torch.equal(m.pose_net(s), pose(s))
    tensors = load_file(str(path))
    assert all(k.startswith(("depth.", "pose.")) for k in tensors)


def test_round_trip_cc_without_pose(tmp_path):
    cfg = ModelConfig(variant="CC", height=64, width=64)
    net = build_depth_net(cfg)
    save_weights(tmp_path / "cc.safetensors", cfg, net)
    m = load_weights(tmp_path / "cc.safetensors", expect=cfg)
    assert m.pose_net is None and m.cfg.variant == "CC"


def test_missing_file(tmp_path):
    _raises(tmp_path / "nope.safetensors", "not found")


def test_not_safetensors(tmp_path, saved):
    p = tmp_path / "pickle.safetensors"
    torch.save({"a": torch.zeros(2)}, p)
    _raises(p, "not a readable safetensors")
    data = saved[0].read_bytes()
    t = tmp_path / "truncated.safetensors"
    t.write_bytes(data[: len(data) // 2])
    _raises(t, "truncated")


def test_no_metadata(tmp_path):
    p = tmp_path / "plain.safetensors"
    save_file({"depth.x": torch.zeros(2)}, str(p))
    _raises(p, "without dlnet metadata")


def test_other_variant_and_resolution(saved):
    _raises(saved[0], r"weights are for variant LL at 96x64, expected variant CC at 416x128",
            expect=ModelConfig(variant="CC"))
    _raises(saved[0], "expected variant LL at 416x128", expect=ModelConfig())


def _rewrite(src, dst, edit):
    tensors = load_file(str(src))
    from safetensors import safe_open

    with safe_open(str(src), "pt") as f:
        meta = f.metadata()
    tensors, meta = edit(tensors, meta)
    save_file(tensors, str(dst), metadata=meta)
    return dst


def test_missing_unexpected_and_misshapen_tensors(tmp_path, saved):
    key = "depth.encoder.embed.fc.weight"

    def drop(t, m):
        t.pop(key)
        return t, m

    def extra(t, m):
        t["depth.extra"] = torch.zeros(1)
        return t, m

    def shape(t, m):
        t[key] = torch.zeros(3, 3)
        return t, m

    def badprefix(t, m):
        t["junk"] = torch.zeros(1)
        return t, m

    def badcfg(t, m):
        m["model_config"] = json.dumps({"variant": "LL", "bogus": 1})
        return t, m

    _raises(_rewrite(saved[0], tmp_path / "a.safetensors", drop), "1 missing")
    _raises(_rewrite(saved[0], tmp_path / "b.safetensors", extra), "1 unexpected")
    _raises(_rewrite(saved[0], tmp_path / "c.safetensors", shape), "has shape")
    _raises(_rewrite(saved[0], tmp_path / "d.safetensors", badprefix), "unexpected tensor")
    _raises(_rewrite(saved[0], tmp_path / "e.safetensors", badcfg), "unknown fields")


def test_default_weights_path():
    try:
        p = default_weights_path()
    except DlnetError as exc:
        assert "--weights" in str(exc)
    else:
        assert p.name == "dlnet-ll-416x128.safetensors"


def test_error_is_one_line_through_the_cli(tmp_path):
    # the library error reaches users as one stderr line, exit code 2 (checked via a tiny script)
    code = ("import sys; from dlnet_cli.models.weights import load_weights; from dlnet_cli.cli.app import error_line\n"
            "from dlnet_cli.errors import DlnetError\n"
            f"try: load_weights({str(tmp_path / 'x.safetensors')!r})\n"
            "except DlnetError as e: error_line(str(e)); sys.exit(2)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not found" in r.stderr


def test_float16_file_is_half_the_size_and_loads_into_float32(saved, tmp_path):
    path, depth, pose = saved
    half = tmp_path / "half.safetensors"
    save_weights(half, CFG, depth, pose, {"trained_on": "synth"}, dtype=torch.float16)
    assert half.stat().st_size < 0.55 * path.stat().st_size
    assert all(v.dtype == torch.float16 for v in load_file(str(half)).values() if v.is_floating_point())
    m = load_weights(half)
    assert m.metadata == {"trained_on": "synth"}
    assert all(p.dtype == torch.float32 for p in m.depth_net.parameters())
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert (m.depth_net(x)[0] - depth(x)[0]).abs().max() < 1e-2
