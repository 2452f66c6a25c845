"""int8 quantisation (``dlnet_cli.inference.quantize``): the exclusion rules on a hand-built graph, excluded nodes
stay fp32 in the quantised network (no DequantizeLinear feeds them), the cache name follows the recipe version,
calibration refuses validation / evaluation seeds, and the shipped recipe stays close to fp32 on a small random-init
LL network (64x128) with ONNX Runtime."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxscript")

INT8_TOL = 2e-1  # max abs disparity vs eager fp32; measured 9.8e-2 (random-init LL 64x128, 4 frames of seed 1001)


def _toy_graph():
    """x (1, 3, 8, 8) -> embed Conv (float kernel) -> stats Conv (kernel of counts, group 3) -> MatMul by a
    weight -> MatMul with itself (activation x activation) -> y; plus a MatMul of two constants added in."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    inits = [
        numpy_helper.from_array(rng.normal(size=(3, 3, 3, 3)).astype(np.float32), "w_embed"),
        numpy_helper.from_array(np.array([0, 1, 2, 4], np.float32).repeat(7)[:27].reshape(3, 1, 3, 3), "w_count"),
        numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), "w_fc"),
        numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), "c1"),
        numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), "c2"),
    ]
    nodes = [
        helper.make_node("Conv", ["x", "w_embed"], ["a"], name="embed", pads=[1, 1, 1, 1]),
        helper.make_node("Conv", ["a", "w_count"], ["b"], name="stats", pads=[1, 1, 1, 1], group=3),
        helper.make_node("MatMul", ["b", "w_fc"], ["c"], name="fc"),
        helper.make_node("MatMul", ["c1", "c2"], ["k"], name="fold"),
        helper.make_node("Add", ["c", "k"], ["d"], name="add"),
        helper.make_node("MatMul", ["d", "d"], ["y"], name="attn"),
    ]
    graph = helper.make_graph(nodes, "toy", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 8, 8])], inits)
    return helper.make_model(graph)


def test_exclusion_rules_pick_the_named_layers():
    from dlnet_cli.inference.quantize import excluded_nodes

    m = _toy_graph()
    assert excluded_nodes(m, ("stats",)) == ["stats"]  # counting kernel; the float embed kernel is not one
    assert excluded_nodes(m, ("const",)) == ["fold"]
    assert excluded_nodes(m, ("act",)) == ["attn"]
    assert excluded_nodes(m, ("embed",)) == ["embed"]
    assert excluded_nodes(m, ("embed2",)) == ["embed", "stats"]
    assert excluded_nodes(m, ("head",)) == ["attn"]
    assert excluded_nodes(m, ("head3",)) == ["attn", "fc", "fold"]  # breadth-first back from y
    assert excluded_nodes(m, ("stats", "embed", "stats")) == ["stats", "embed"]  # no duplicates


def test_recipe_and_seed_checks():
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.inference.quantize import Recipe, calibration_frames

    with pytest.raises(DlnetError, match="unknown calibration method"):
        Recipe(method="kl")
    with pytest.raises(DlnetError, match="unknown exclusion rule"):
        Recipe(exclude=("tail2",))
    with pytest.raises(DlnetError, match="seeds >= 900"):
        calibration_frames(64, 32, 2, seed=900)


def test_cache_name_follows_the_recipe_version(tmp_path, monkeypatch):
    from dlnet_cli.inference import quantize

    fp32 = tmp_path / "depth-LL-x.onnx"
    fp32.write_bytes(b"fp32")
    (tmp_path / "depth-LL-x-int8.onnx").write_bytes(b"v1 recipe")  # the first recipe's cache name
    calls = []

    def fake_quantize(src, dst, inputs, recipe):
        calls.append(dst.name)
        dst.write_bytes(b"new")
        return dst

    monkeypatch.setattr(quantize, "quantize_int8", fake_quantize)
    monkeypatch.setattr(quantize, "recipe_inputs", lambda model, kind, recipe: [])
    v = quantize.RECIPE_VERSION
    assert v >= 2 and quantize.int8_path(fp32).name == f"depth-LL-x-r{v}-int8.onnx"
    assert quantize.cached_int8(None, "depth", fp32).read_bytes() == b"new"  # the old file is not reused
    assert quantize.cached_int8(None, "depth", fp32).name == f"depth-LL-x-r{v}-int8.onnx"
    assert calls == [f"depth-LL-x-r{v}-int8.onnx"]  # then cached
    monkeypatch.setattr(quantize, "RECIPE_VERSION", v + 1)
    assert quantize.cached_int8(None, "depth", fp32).name == f"depth-LL-x-r{v + 1}-int8.onnx"
    assert len(calls) == 2  # a changed recipe quantises again


@pytest.fixture(scope="module")
def small_int8(tmp_path_factory):
    """``(model, fp32 path, int8 path, frames x)``: random-init LL 64x128, its depth export and the int8 model of
    the shipped recipe (cached in a module temporary folder), 4 frames of a held-out drive ``(4, 3, 64, 128)``."""
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.inference.export import cached_onnx
    from dlnet_cli.inference.quantize import cached_int8
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel
    from dlnet_cli.synth import SynthDrive

    torch.manual_seed(0)
    cfg = ModelConfig(variant="LL", height=64, width=128)
    model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
    model.sha256 = "test-quantize-ll-64x128-seed0"
    fp32 = cached_onnx(model, "depth", tmp_path_factory.mktemp("onnx"), note=False)
    drive = SynthDrive(1001, frames=4, size=(128, 64))
    x = torch.from_numpy(np.stack([drive.render(i)[0] for i in range(4)])).permute(0, 3, 1, 2).float() / 255.0
    return model, fp32, cached_int8(model, "depth", fp32), x


def test_excluded_nodes_stay_fp32(small_int8):
    from dlnet_cli.inference.quantize import RECIPE, excluded_nodes, preprocess

    _, fp32, q, _ = small_int8
    pre = onnx.load(str(preprocess(fp32, q.with_name("pre.onnx"))))
    excluded = excluded_nodes(pre, RECIPE.exclude)
    first = next(n.name for n in pre.graph.node if n.op_type == "Conv")
    assert first in excluded  # the embedding (and the soft split's statistics conv where the graph has one)
    g = onnx.load(str(q)).graph
    producer = {o: n.op_type for n in g.node for o in n.output}
    nodes = {n.name: n for n in g.node}

    def dequantised(name: str) -> bool:
        return any(producer.get(i) == "DequantizeLinear" for i in nodes[name].input)

    assert not any(dequantised(n) for n in excluded), excluded
    convs = [n.name for n in g.node if n.op_type == "Conv" and n.name not in excluded]
    assert convs and all(dequantised(n) for n in convs)  # the other convolutions are int8
    if "MatMul" not in RECIPE.op_types:  # recipe 3: convolutions only
        assert not any(dequantised(n.name) for n in g.node if n.op_type == "MatMul")


def test_int8_close_to_fp32_on_onnxruntime(small_int8):
    import torch

    from dlnet_cli.inference.backends import OrtNet

    model, _, q, x = small_int8
    with torch.inference_mode():
        ref = model.depth_net(x)[0]
    out = OrtNet(q, "depth", threads=2)(x)[0]
    err = float((out - ref).abs().max())
    assert 0 < err <= INT8_TOL, err  # quantised (not fp32), and close
