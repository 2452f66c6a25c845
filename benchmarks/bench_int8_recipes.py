"""int8 recipe sweep: AbsRel change vs eager fp32 of the depth network quantised with each recipe
(:class:`dlnet_cli.inference.quantize.Recipe`), on validation data only, and the disparity error vs fp32.

    dlnet synth /tmp/v900 --seed 900 --frames 30 --size 416x128 --scene street
    python benchmarks/bench_int8_recipes.py --synth /tmp/v900 --kitti ../shared/data/kitti-object-val [--recipes a,b]

``--synth``: a ``dlnet synth`` folder (protocol none); ``--kitti``: ``image_2`` + ``gt_depth`` (16-bit PNG / 256,
eigen protocol). Never point it at a measurement set (kitti-raw-seq, synthetic seeds >= 1000) to choose a recipe.
ONNX Runtime, ``--threads`` intra-op threads; the bundled weights unless ``--weights``. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dlnet_cli.inference.quantize import CALIB_SEEDS, RECIPE, Recipe

MIXED = CALIB_SEEDS  # training seeds of the mixed (v2) calibration drives
RECIPES: dict[str, Recipe] = {  # name -> recipe (see Recipe; "+" joins exclusion rules, "/" another option)
    "v1": Recipe(preprocess=False, exclude=()),  # the first shipped recipe (RECIPE_VERSION 1)
    "pre": Recipe(exclude=()),
    "pre+stats": Recipe(exclude=("stats",)),
    "pre+stats+embed": Recipe(exclude=("stats", "embed")),
    "pre+stats+embed+head3": Recipe(exclude=("stats", "embed", "head3")),
    "pre+stats+embed+head15": Recipe(exclude=("stats", "embed", "head15")),
    "pre+stats+embed/mixed8x12": Recipe(exclude=("stats", "embed"), seeds=MIXED, frames=12, scene="mixed"),
    "pre+stats+embed+head3/mixed8x12": Recipe(exclude=("stats", "embed", "head3"), seeds=MIXED, frames=12,
                                              scene="mixed"),
    "pre+stats+embed+head15/mixed8x12": Recipe(exclude=("stats", "embed", "head15"), seeds=MIXED, frames=12,
                                               scene="mixed"),
    "pre+stats+embed/percentile": Recipe(exclude=("stats", "embed"), method="percentile"),
    "pre+stats+embed+act": Recipe(exclude=("stats", "embed", "act")),
    "pre+stats/matmul": Recipe(exclude=("stats",), op_types=("MatMul",)),
    "pre+stats+embed+act/mixed8x12": Recipe(exclude=("stats", "embed", "act"), seeds=MIXED, frames=12, scene="mixed"),
    "pre+embed/conv/mixed8x12": Recipe(exclude=("embed",), op_types=("Conv",), seeds=MIXED, frames=12, scene="mixed"),
    "shipped": RECIPE,
}


def _score(model, net, synth: list[Path], kitti: Path | None) -> dict[str, float]:
    from dlnet_cli.evaluate.depth import evaluate_depth, folder_samples
    from dlnet_cli.inference.predictor import FramePredictor, NetworkDepth

    pred = FramePredictor(NetworkDepth(model, "cpu", net=net), (model.cfg.width, model.cfg.height))
    out: dict[str, float] = {}
    for folder in synth:
        rep = evaluate_depth(folder_samples(folder / "frames", folder / "gt" / "depth"), pred, protocol="none")
        out[folder.name] = float(rep.summary["abs_rel"])
    if kitti is not None:
        rep = evaluate_depth(folder_samples(kitti / "image_2", kitti / "gt_depth", 256.0), pred, protocol="eigen")
        out["kitti"] = float(rep.summary["abs_rel"])
    return out


def _disp_error(model, net, frames: np.ndarray) -> float:
    """Mean abs disparity difference vs eager fp32 on ``frames (N, h, w, 3)`` uint8."""
    import torch

    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    with torch.inference_mode():
        ref = model.depth_net(x)[0]
    return float((net(x)[0] - ref).abs().mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", type=Path, action="append", default=[],
                    help="dlnet synth folder of a validation drive (seeds 900-999); repeatable")
    ap.add_argument("--kitti", type=Path, help="folder with image_2/ and gt_depth/ (a validation set)")
    ap.add_argument("--recipes", default=",".join(RECIPES), help="comma-separated names of RECIPES")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    from dlnet_cli.inference.backends import OrtNet
    from dlnet_cli.inference.export import cached_onnx
    from dlnet_cli.inference.quantize import quantize_int8, recipe_inputs
    from dlnet_cli.models.weights import default_weights_path, load_weights

    model = load_weights(args.weights or default_weights_path())
    fp32 = cached_onnx(model, "depth")
    frames = None
    if args.synth:
        from dlnet_cli.io.images import read_rgb

        frames = np.stack([read_rgb(p) for f in args.synth for p in sorted((f / "frames").glob("*.png"))])
    base = _score(model, model.depth_net.eval(), args.synth, args.kitti)
    keys = list(base)
    head = " | ".join(f"{k} AbsRel change" for k in keys)
    print(f"| recipe | {head} | mean abs disp err (synth) | quantise s |")
    print("|---" * (len(keys) + 3) + "|")
    print("| torch fp32 (AbsRel) | " + " | ".join(f"{base[k]:.5f}" for k in keys) + " | 0 | |")
    with tempfile.TemporaryDirectory(prefix="dlnet-int8-sweep-") as tmp:
        for name in args.recipes.split(","):
            recipe = RECIPES[name]
            t = time.perf_counter()
            q = quantize_int8(fp32, Path(tmp) / "q.onnx", recipe_inputs(model, "depth", recipe), recipe)
            dt = time.perf_counter() - t
            net = OrtNet(q, "depth", args.threads)
            s = _score(model, net, args.synth, args.kitti)
            err = _disp_error(model, net, frames) if frames is not None else float("nan")
            cols = " | ".join(f"{s[k] - base[k]:+.5f}" for k in keys)
            print(f"| {name} | {cols} | {err:.2e} | {dt:.0f} |", flush=True)


if __name__ == "__main__":
    main()
