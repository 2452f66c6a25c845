"""Store a dlnet weights file's floating tensors in another dtype (the bundled file is float16), keeping its metadata
and recording ``dtype``, ``recipe`` and ``model_card``; loading casts them back into float32 networks. A helper of
the training recipes in scripts/ (runs in seconds).

    python scripts/cast_weights.py SRC DST float16 "scripts/device_train_v2.sh"
"""

from __future__ import annotations

import sys

import torch
from safetensors import safe_open
from safetensors.torch import save_file


def cast_weights(src: str, dst: str, dtype: str, recipe: str) -> None:
    """Write ``src``'s tensors to ``dst`` with floating ones cast to ``torch.<dtype>``."""
    with safe_open(src, framework="pt") as f:
        meta = dict(f.metadata() or {})
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    dt = getattr(torch, dtype)
    tensors = {k: (v.to(dt) if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    meta.update({"dtype": dtype, "recipe": recipe, "model_card": "weights/README.md"})
    save_file(tensors, dst, metadata=meta)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit("usage: cast_weights.py SRC DST DTYPE RECIPE")
    cast_weights(*sys.argv[1:5])
