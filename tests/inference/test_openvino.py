"""The OpenVINO backend: fp32 matches eager PyTorch as the ONNX Runtime backend does (1e-4, see
``test_onnx_export.py``), bf16 (``INFERENCE_PRECISION_HINT``) runs bf16 kernels where the CPU has them in hardware,
int8 runs OpenVINO's int8 kernels on the ONNX Runtime QDQ model; small random-init LL networks (64x128), exports
cached in a module temporary folder."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

pytest.importorskip("openvino")
pytest.importorskip("onnxscript")

TOL = 1e-4  # the onnxruntime tests' tolerance (max abs, disparity / pose vector)
BF16_TOL = 5e-2  # measured: 1.9e-2 disparity, 5.5e-5 pose (random-init LL 64x128, this AMX CPU; fused graph: 9.7e-2)
INT8_TOL = 2e-1  # measured: 8.0e-2 disparity, 4.5e-4 pose (ONNX Runtime on the same QDQ model: 8.1e-2 disparity)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """``(model, cache folder, inputs)``: random-init LL 64x128 (a fake sha256 so that its exports are cached),
    three frames of a held-out synthetic drive and their two snippets."""
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel
    from dlnet_cli.synth import SynthDrive

    torch.manual_seed(0)
    cfg = ModelConfig(variant="LL", height=64, width=128)
    model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
    model.sha256 = "test-openvino-ll-64x128-seed0"
    drive = SynthDrive(1001, frames=4, size=(128, 64))
    frames = np.stack([drive.render(i)[0] for i in range(4)])
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0  # (4, 3, h, w)
    snippets = torch.stack([x[:3].reshape(9, 64, 128), x[1:].reshape(9, 64, 128)])
    return model, tmp_path_factory.mktemp("onnx"), {"depth": x, "pose": snippets}


def _errors(small, precision: str):
    """Max abs error vs eager fp32 per network, and the OpenVINO nets."""
    import torch

    from dlnet_cli.inference.backends import make_net

    model, cache, inputs = small
    errs, nets = {}, {}
    for kind, x in inputs.items():
        net = nets[kind] = make_net(model, kind, "openvino", precision, threads=2, cache=cache)
        with torch.inference_mode():
            ref = model.depth_net(x)[0] if kind == "depth" else model.pose_net(x)
        out = net(x)
        out = out[0] if kind == "depth" else out
        assert out.shape == ref.shape and out.dtype == torch.float32
        errs[kind] = float((out - ref).abs().max())
    return errs, nets


def _kernel_precisions(net) -> Counter:
    """``(layer type, runtime precision)`` counts of the compiled model's Convolution / FullyConnected / MatMul."""
    ops = net.compiled.get_runtime_model().get_ops()
    rt = [(op.get_rt_info()["layerType"].astype(str), op.get_rt_info()["runtimePrecision"].astype(str)) for op in ops]
    return Counter(r for r in rt if r[0] in ("Convolution", "FullyConnected", "MatMul"))


def test_openvino_fp32_matches_eager(small):
    from dlnet_cli.inference.backends import resolve_backend

    assert resolve_backend("openvino", "fp32") == "openvino"
    errs, nets = _errors(small, "fp32")
    assert errs["depth"] <= TOL and errs["pose"] <= TOL, errs
    assert str(nets["depth"].compiled.get_property("INFERENCE_PRECISION_HINT")) == "<Type: 'float32'>"
    assert {p for _, p in _kernel_precisions(nets["depth"])} == {"f32"}  # not the AMX default (bf16)
    # the outputs are copies: a second call does not overwrite the first one's
    model, _, inputs = small
    a = nets["depth"](inputs["depth"])[0]
    a0 = a.clone()
    nets["depth"](inputs["depth"].flip(0))
    assert bool((a == a0).all())


def test_openvino_bf16_where_the_cpu_has_it(small):
    from dlnet_cli.inference.backends import cpu_has_bf16

    if not cpu_has_bf16():
        pytest.skip("this CPU has no avx512_bf16 / AMX: bf16 is refused, never emulated")
    errs, nets = _errors(small, "bf16")
    assert 0 < errs["depth"] <= BF16_TOL and errs["pose"] <= BF16_TOL, errs
    assert "bf16" in {p for _, p in _kernel_precisions(nets["depth"])}
    # bf16 compiles the reference soft split (cached as -ref), which is the same function at fp32
    import torch

    from dlnet_cli.inference.backends import OpenVinoNet

    model, cache, inputs = small
    ref_files = sorted(cache.glob("*-ref.onnx"))
    assert [f.name.split("-")[0] for f in ref_files] == ["depth", "pose"]
    with torch.inference_mode():
        eager = model.depth_net(inputs["depth"])[0]
    assert float((OpenVinoNet(ref_files[0], "depth", 2)(inputs["depth"])[0] - eager).abs().max()) <= TOL


def test_openvino_int8_runs_int8_kernels(small):
    from dlnet_cli.inference.backends import openvino_capabilities

    if "INT8" not in openvino_capabilities():
        pytest.skip("OpenVINO's CPU plugin offers no INT8 here")
    errs, nets = _errors(small, "int8")
    assert 0 < errs["depth"] <= INT8_TOL and errs["pose"] <= INT8_TOL, errs
    for kind in ("depth", "pose"):
        assert {"u8", "i8"} & {p for _, p in _kernel_precisions(nets[kind])}, kind
    assert sorted(p.name.split("-")[0] for p in small[1].glob("*-int8.onnx")) == ["depth", "pose"]  # QDQ, cached


def test_openvino_precision_checks(monkeypatch):
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.inference import backends

    with pytest.raises(DlnetError, match="bf16 in hardware"):
        backends.resolve_backend("openvino", "bf16", flags={"avx2", "fma"})
    monkeypatch.setattr(backends, "openvino_capabilities", lambda: {"FP32", "BF16"})
    assert backends.resolve_backend("openvino", "bf16", flags={"amx_bf16"}) == "openvino"
    with pytest.raises(DlnetError) as exc:
        backends.resolve_backend("openvino", "int8")
    assert "does not offer int8" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(DlnetError, match="int8 runs on --backend onnxruntime or openvino"):
        backends.resolve_backend("torch", "int8")


def test_openvino_compile_error_is_one_line(tmp_path):
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.inference.backends import OpenVinoNet

    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model")
    with pytest.raises(DlnetError) as exc:
        OpenVinoNet(bad, "depth")
    assert "OpenVINO could not compile bad.onnx" in str(exc.value) and "\n" not in str(exc.value)
