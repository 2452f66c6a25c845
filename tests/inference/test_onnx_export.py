"""The ONNX export of the depth and pose networks matches eager PyTorch fp32 to 1e-4 (bundled weights on synthetic
frames and a real KITTI frame, random weights on synthetic frames), is cached per weights file and export version,
and the backends give the eager providers' outputs.

Exports take the soft split's stable statistics (``SSMLP.stable_stats``); eager float32 takes the fast ones by
default, which are ~6e-4 off the exact disparity on real frames with saturated sky. So the export is compared with
eager PyTorch on the same (stable) formulation to 1e-4, and with eager's fast default to its measured 5e-3."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

KITTI = Path(__file__).resolve().parents[3] / "shared" / "data" / "kitti-object-val" / "image_2"
TOL = 1e-4


def _frames(width: int, height: int, real: bool = True) -> np.ndarray:
    """(N, h, w, 3) uint8: three frames of a held-out synthetic drive, plus one KITTI frame when available."""
    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.io.images import read_rgb
    from dlnet_cli.synth import SynthDrive

    drive = SynthDrive(1001, frames=3, size=(width, height))
    frames = [drive.render(i)[0] for i in range(3)]
    real = sorted(KITTI.glob("*.png"))[:1] if real else []
    if real:
        rgb = read_rgb(real[0])
        frames.append(Preprocessor((rgb.shape[1], rgb.shape[0]), (width, height))(rgb))
    return np.stack(frames)


def _stable(module, value: bool | None) -> None:
    """Force (True) or reset to auto (None) the stable soft-split statistics of every SSMLP of ``module``."""
    from dlnet_cli.models.ssmlp import SSMLP

    for m in module.modules():
        if isinstance(m, SSMLP):
            m.stable = value


def _check(model, cache: Path, real: bool = True) -> None:
    import torch

    from dlnet_cli.inference.backends import OrtNet
    from dlnet_cli.inference.export import cached_onnx

    frames = _frames(model.cfg.width, model.cfg.height, real)
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0  # (N, 3, h, w)
    snippets = torch.stack([x[:3].reshape(9, *x.shape[2:]), x[1:4].reshape(9, *x.shape[2:]) if len(x) > 3
                            else x[[2, 1, 0]].reshape(9, *x.shape[2:])])  # (2, 9, h, w)
    for kind, inp in (("depth", x), ("pose", snippets)):
        net = OrtNet(cached_onnx(model, kind, cache, note=False), kind, threads=2)
        module = model.depth_net if kind == "depth" else model.pose_net
        with torch.inference_mode():
            fast = module(inp)
            _stable(module, True)
            ref = module(inp)
            _stable(module, None)
        ref, fast = (ref[0], fast[0]) if kind == "depth" else (ref, fast)
        out = net(inp)
        out = out[0] if kind == "depth" else out
        assert float((out - fast).abs().max()) <= 5e-3  # eager's fast default statistics
        assert out.shape == ref.shape
        err = (out - ref).abs().flatten(1).amax(1)  # per input (the real frame's saturated sky included)
        assert float(err.max()) <= TOL, f"{model.cfg.variant} {kind}: max abs error {err.tolist()} vs eager"


def test_bundled_ll_export_matches_eager_and_is_cached(tmp_path):
    from dlnet_cli.inference.export import cached_onnx
    from dlnet_cli.models.weights import default_weights_path, load_weights

    model = load_weights(default_weights_path())
    assert model.cfg.fused_soft_split
    _check(model, tmp_path)
    files = sorted(tmp_path.glob("*.onnx"))
    assert [f.name.split("-")[0] for f in files] == ["depth", "pose"]
    assert all(model.sha256[:20] in f.name for f in files)
    mtime = files[0].stat().st_mtime_ns
    assert cached_onnx(model, "depth", tmp_path, note=False) == files[0] and files[0].stat().st_mtime_ns == mtime


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["LL", "CC"])
def test_random_weights_export_matches_eager(tmp_path, variant):
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel

    torch.manual_seed(0)
    cfg = ModelConfig(variant=variant, height=64, width=128)
    model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
    _check(model, tmp_path, real=False)  # synthetic frames (the real one is held to TOL with the bundled weights)


def test_export_version_is_in_the_cache_key(tmp_path, monkeypatch):
    """A bumped export version names a new file: a cached export of the previous graph is never reused."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.inference import export
    from dlnet_cli.models.weights import LoadedModel

    model = LoadedModel(ModelConfig(height=64, width=128), None, None)
    model.sha256 = "0123456789abcdef0123456789"
    stale = tmp_path / export.onnx_name(model, "depth")
    stale.write_bytes(b"old graph")
    calls = []
    monkeypatch.setattr(export, "export_onnx", lambda m, kind, path, fused=True: calls.append(path) or path)
    assert export.cached_onnx(model, "depth", tmp_path, note=False) == stale and not calls  # same version: cached
    monkeypatch.setattr(export, "EXPORT_VERSION", export.EXPORT_VERSION + 1)
    fresh = export.cached_onnx(model, "depth", tmp_path, note=False)
    assert fresh != stale and calls == [fresh] and f"-v{export.EXPORT_VERSION}-" in fresh.name


def test_backend_selection_and_errors(monkeypatch, capsys):
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.inference import backends

    assert backends.resolve_backend("auto", "fp32") == "onnxruntime"
    assert "backend auto -> onnxruntime (fp32)" in capsys.readouterr().err
    assert backends.resolve_backend("torch", "fp32") == "torch"
    with pytest.raises(DlnetError, match="bf16 in hardware"):
        backends.resolve_backend("torch", "bf16", flags={"avx2", "fma"})
    assert backends.resolve_backend("torch", "bf16", flags={"avx512_bf16"}) == "torch"
    with pytest.raises(DlnetError, match="no bf16 CPU kernels"):
        backends.resolve_backend("onnxruntime", "bf16", flags={"amx_bf16"})
    with pytest.raises(DlnetError, match="int8 runs on --backend onnxruntime"):
        backends.resolve_backend("torch", "int8")
    with pytest.raises(DlnetError, match="--backend must be one of"):
        backends.resolve_backend("tvm", "fp32")
    monkeypatch.setitem(sys.modules, "openvino", None)
    with pytest.raises(DlnetError) as exc:
        backends.resolve_backend("openvino", "fp32")
    assert "pip install 'dlnet-cli[openvino]'" in str(exc.value) and "\n" not in str(exc.value)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # a plain install without the runtime: torch fallback
    assert backends.resolve_backend("auto", "fp32") == "torch"
    assert "auto -> torch" in capsys.readouterr().err
    with pytest.raises(DlnetError, match=r"pip install 'dlnet-cli\[onnx\]'"):
        backends.resolve_backend("onnxruntime", "fp32")


def test_providers_agree_across_backends(tmp_path, monkeypatch):
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.inference.backends import BackendChoice, build_providers
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel

    monkeypatch.setenv("DLNET_CACHE_DIR", str(tmp_path))
    torch.manual_seed(0)
    cfg = ModelConfig(variant="CC", height=64, width=128)
    model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
    frames = _frames(128, 64)[:3]
    out = {}
    for backend in ("torch", "onnxruntime"):
        depth, pose = build_providers(model, BackendChoice(backend, "fp32", 2), need_pose=True)
        out[backend] = depth(frames, [0, 1, 2]), pose(frames[None], [1])
    for a, b in zip(out["torch"], out["onnxruntime"], strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_allclose(out["onnxruntime"][0], out["torch"][0], rtol=1e-4)
    np.testing.assert_allclose(out["onnxruntime"][1], out["torch"][1], atol=1e-4)
