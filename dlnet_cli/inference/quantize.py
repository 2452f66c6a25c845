"""int8 post-training static quantisation of the exported networks (ONNX Runtime ``quantize_static``, QDQ format,
int8 weights per channel, uint8 activations), calibrated on synthetic frames of training-seed drives (never an
evaluation seed: :class:`~dlnet_cli.synth.SynthDrive` seeds >= 900 are validation / held out). Cached beside the
fp32 export, the file name keyed by :data:`RECIPE_VERSION`.

The recipe (:data:`RECIPE`, version 3, chosen on validation data only with ``benchmarks/bench_int8_recipes.py``):

* ``quant_pre_process`` first (shape inference, ONNX Runtime's basic optimisations): the exporter computes the
  folded soft-split weights (``W * gamma``) in the graph, so without constant folding the quantiser got them as
  computed tensors (uint8 per tensor on calibrated ranges) instead of int8 per-channel weights;
* the soft-split *statistics* convolution (window sums of ``(sum_c x, sum_c x^2)`` before the disparity conv,
  whose variance ``E[x^2] - E[x]^2`` cancels) and the first (embedding) convolution stay fp32, as LayerNorm, softmax
  and GELU do (only Conv + MatMul are quantised): the embedding's input range calibrated on synthetic frames clipped
  real images (saturated sky; kitti-object-val: mean disparity error 1.9e-2 from that layer alone);
* calibration on 12 frames each of 8 mixed (v2: city / residential / highway / rural, traffic, lighting) training
  drives instead of 24 frames of one v1 street (kitti-object-val AbsRel change +0.0136 -> +0.0015);
* version 3, for export version 2 (the soft split's *stable* statistics: per-pixel centring, law of total
  variance, the pixel means' share of the numerator as a small MatMul of unfolded mean differences): only the
  convolutions are quantised (the MatMuls - Linformer projections, attention, 1x1 soft splits, the mean-difference
  products - stay fp32). With version 2's Conv + MatMul on that graph the mixed validation drive 902 moved by
  +0.019 and kitti-object-val by +0.0056; convolutions only: +0.0001 / +0.0024.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dlnet_cli.errors import DlnetError

RECIPE_VERSION = 3  # bump whenever the recipe (or its calibration data) changes: a new cache name
CALIB_SEED = 7  # a training seed (the v1 recipe: 24 frames of its v1 street)
CALIB_FRAMES = 24
CALIB_SEEDS = tuple(range(11, 19))  # training seeds of the shipped recipe's 8 mixed (v2) drives, 12 frames each
OP_TYPES = ("Conv", "MatMul")  # LayerNorm, softmax, GELU (and the element-wise soft-split statistics) stay fp32
EXCLUDE_RULES = ("stats", "const", "act", "embed", "head")


@dataclass(frozen=True)
class Recipe:
    """How to quantise: op types, calibration (``method`` minmax / entropy / percentile, drives ``seeds`` x
    ``frames`` frames of ``scene``), ``preprocess`` (:func:`preprocess`), ``exclude`` rules (:func:`excluded_nodes`;
    ``head`` / ``embed`` take a count, e.g. ``head2``) and ONNX Runtime ``extra`` options."""

    op_types: tuple[str, ...] = OP_TYPES
    method: str = "minmax"
    seeds: tuple[int, ...] = (CALIB_SEED,)
    frames: int = CALIB_FRAMES
    scene: str = "street"
    preprocess: bool = True
    exclude: tuple[str, ...] = ("stats", "const")
    extra: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.method not in ("minmax", "entropy", "percentile"):
            raise DlnetError(f"unknown calibration method {self.method!r}: minmax, entropy or percentile")
        for rule in self.exclude:
            if rule.rstrip("0123456789") not in EXCLUDE_RULES:
                raise DlnetError(f"unknown exclusion rule {rule!r}: one of {', '.join(EXCLUDE_RULES)}")


# the shipped recipe (RECIPE_VERSION 3), chosen on validation drives 900-902 and kitti-object-val only
RECIPE = Recipe(op_types=("Conv",), seeds=CALIB_SEEDS, frames=12, scene="mixed", exclude=("embed",))


def calibration_frames(width: int, height: int, frames: int = CALIB_FRAMES, seed: int = CALIB_SEED,
                       scene: str = "street") -> np.ndarray:
    """``(frames, height, width, 3)`` uint8 frames of a synthetic drive at the model's resolution."""
    from dlnet_cli.synth import SynthDrive
    from dlnet_cli.synth.spec import WorldSpec

    if seed >= 900:
        raise DlnetError(f"calibration seed {seed}: seeds >= 900 are validation / evaluation drives")
    spec = None if scene == "street" else WorldSpec.v2(scene)  # type: ignore[arg-type]
    drive = SynthDrive(seed, frames=frames, size=(width, height), spec=spec)
    return np.stack([drive.render(i)[0] for i in range(frames)])


def calibration_inputs(model: Any, kind: str, frames: np.ndarray) -> list[np.ndarray]:
    """Network inputs ``(1, C, h, w)`` float32 in [0, 1] of ``frames (N, h, w, 3)`` uint8 (one drive): single images
    (depth) or consecutive snippets of 3 (pairs for a pairwise pose network)."""
    x = frames.astype(np.float32).transpose(0, 3, 1, 2) / np.float32(255.0)  # (N, 3, h, w)
    if kind == "depth":
        return [x[i:i + 1] for i in range(len(x))]
    n = 3 if getattr(model.cfg, "pose_input", "snippet") == "snippet" else 2
    return [x[i:i + n].reshape(1, 3 * n, *x.shape[2:]) for i in range(len(x) - n + 1)]


def recipe_inputs(model: Any, kind: str, recipe: Recipe = RECIPE) -> list[np.ndarray]:
    """The calibration inputs of ``recipe``: :func:`calibration_inputs` of each of its drives."""
    out: list[np.ndarray] = []
    for seed in recipe.seeds:
        frames = calibration_frames(model.cfg.width, model.cfg.height, recipe.frames, seed, recipe.scene)
        out += calibration_inputs(model, kind, frames)
    return out


def preprocess(fp32_path: str | Path, out_path: str | Path) -> Path:
    """ONNX Runtime's ``quant_pre_process`` (shape inference, basic graph optimisations: constant folding)."""
    from onnxruntime.quantization import quant_pre_process

    quant_pre_process(str(fp32_path), str(out_path), skip_symbolic_shape=True)
    return Path(out_path)


def _consumers(graph: Any) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for n in graph.node:
        for i in n.input:
            out.setdefault(i, []).append(n)
    return out


def _walk(graph: Any, forward: bool, op_types: tuple[str, ...], count: int) -> list[str]:
    """The first ``count`` ``op_types`` nodes met walking breadth-first from the graph inputs (``forward``) or
    back from its outputs."""
    producer = {o: n for n in graph.node for o in n.output}
    consumers = _consumers(graph)
    queue = [t.name for t in (graph.input if forward else graph.output)]
    seen: set[str] = set()
    found: list[str] = []
    while queue and len(found) < count:
        t = queue.pop(0)
        for n in consumers.get(t, []) if forward else [producer[t]] if t in producer else []:
            if n.name in seen:
                continue
            seen.add(n.name)
            if n.op_type in op_types:
                found.append(n.name)
            queue += list(n.output if forward else n.input)
    return found[:count]


def excluded_nodes(model: Any, rules: tuple[str, ...], op_types: tuple[str, ...] = OP_TYPES) -> list[str]:
    """Names of the ``op_types`` nodes of the ONNX ``model`` (ModelProto) that ``rules`` keep fp32:

    * ``stats``: convolutions with a counting kernel (non-negative integers: the soft split's window sums of the
      channel statistics ``(sum_c x, sum_c x^2)``, e.g. the polyphase patch mean before the disparity conv);
    * ``const``: nodes with constant inputs only (weight folding left in the graph, without ``preprocess``);
    * ``act``: MatMuls of two activations (attention scores, attention x values, Linformer projections);
    * ``embedN`` / ``headN``: the first N nodes from the input / the last N before the outputs (default 1).
    """
    from onnx import numpy_helper

    g = model.graph
    inits = {t.name: t for t in g.initializer}
    out: list[str] = []
    for rule in rules:
        name, count = rule.rstrip("0123456789"), int(rule[len(rule.rstrip("0123456789")):] or 1)
        if name == "stats":
            kernels = {n.name: numpy_helper.to_array(inits[n.input[1]]) for n in g.node
                       if n.op_type == "Conv" and n.input[1] in inits}
            out += [k for k, w in kernels.items() if np.all(w >= 0) and np.array_equal(w, np.round(w))]
        elif name == "const":
            out += [n.name for n in g.node if n.op_type in op_types and all(i in inits for i in n.input if i)]
        elif name == "act":
            out += [n.name for n in g.node if n.op_type == "MatMul" and not any(i in inits for i in n.input)]
        else:
            out += _walk(g, name == "embed", op_types, count)
    return list(dict.fromkeys(out))


def _static_options(recipe: Recipe) -> dict[str, Any]:
    from onnxruntime.quantization import CalibrationMethod

    method = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
              "percentile": CalibrationMethod.Percentile}[recipe.method]
    return {"calibrate_method": method, "extra_options": dict(recipe.extra),
            "op_types_to_quantize": list(recipe.op_types)}


def quantize_int8(fp32_path: str | Path, out_path: str | Path, inputs: list[np.ndarray],
                  recipe: Recipe = RECIPE) -> Path:
    """Static int8 quantisation of the ONNX model ``fp32_path`` calibrated on ``inputs`` with ``recipe``; atomic
    write.

    Raises:
        DlnetError: ONNX Runtime's quantisation tools are missing.
    """
    try:
        import onnx
        from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    except ImportError:
        raise DlnetError("int8 needs ONNX Runtime: pip install 'dlnet-cli[onnx]'") from None
    from dlnet_cli.io.atomic import atomic_path

    out_path = Path(out_path)
    with tempfile.TemporaryDirectory(prefix="dlnet-int8-") as tmp, atomic_path(out_path) as dst:
        src = preprocess(fp32_path, Path(tmp) / "pre.onnx") if recipe.preprocess else Path(fp32_path)
        graph = onnx.load(str(src))
        name = graph.graph.input[0].name
        exclude = excluded_nodes(graph, recipe.exclude, recipe.op_types)

        class Reader(CalibrationDataReader):
            def __init__(self) -> None:
                self.it = iter(inputs)

            def get_next(self) -> dict[str, np.ndarray] | None:
                x = next(self.it, None)
                return None if x is None else {name: x}

        q = Path(tmp) / "q.onnx"
        quantize_static(str(src), str(q), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        nodes_to_exclude=exclude, **_static_options(recipe))
        dst.write_bytes(q.read_bytes())
    return out_path


def int8_path(fp32_path: str | Path, recipe_version: int | None = None) -> Path:
    """The cache file of the int8 model of ``fp32_path``: ``<stem>-r<recipe version>-int8.onnx`` beside it
    (default version: :data:`RECIPE_VERSION`), so that a changed recipe never reuses an older int8 file."""
    fp32_path = Path(fp32_path)
    version = RECIPE_VERSION if recipe_version is None else recipe_version
    return fp32_path.with_name(f"{fp32_path.stem}-r{version}-int8.onnx")


def cached_int8(model: Any, kind: str, fp32_path: str | Path) -> Path:
    """The int8 model (:data:`RECIPE`) beside the fp32 export ``fp32_path`` (:func:`int8_path`): cached, else
    calibrated now."""
    path = int8_path(fp32_path)
    if path.is_file():
        return path
    sys.stderr.write(f"dlnet: quantising the {kind} network to int8 (calibration on synthetic frames): {path}\n")
    return quantize_int8(fp32_path, path, recipe_inputs(model, kind, RECIPE), RECIPE)
