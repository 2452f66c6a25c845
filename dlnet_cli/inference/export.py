"""ONNX export of the depth and pose networks (``torch.onnx.export(dynamo=True)``, opset :data:`OPSET`), cached per
weights file.

The exported graphs are the networks themselves, with a dynamic batch dimension:

* depth: ``images (B, 3, h, w)`` float32 in [0, 1] -> ``disparity (B, 1, h, w)``, the scale-0 sigmoid disparity
  (:func:`~dlnet_cli.models.build.disp_to_depth` stays outside, as for eager PyTorch);
* pose: ``snippets (B, 3 * n, h, w)`` float32 in [0, 1] -> ``poses (B, n - 1, 6)`` (axis-angle, translation).

They match eager PyTorch fp32 to 1e-4 (``tests/inference/test_onnx_export.py``; the fused soft split's statistics
avoid float32 cancellation, see :func:`dlnet_cli.models.ssmlp._patch_stats`). Files are cached under
``$XDG_CACHE_HOME/dlnet/onnx`` (default ``~/.cache/dlnet/onnx``; ``DLNET_CACHE_DIR`` overrides the ``dlnet`` folder),
named by network, variant, resolution, opset, export version, torch version and the weights' sha256; written
atomically. Weights without a sha256 (networks built in memory) are exported to a temporary folder each time.

``fused=False`` exports the reference soft split instead (Unfold -> LayerNorm -> Linear, cache suffix ``-ref``), for
OpenVINO bf16: its ``INFERENCE_PRECISION_HINT bf16`` runs the element-wise ops in bf16 too, where the fused
statistics ``E[x^2] - E[x]^2`` cancel (bundled LL, synthetic frames: disparity off by up to 0.55, mean 0.044), while
the LayerNorm it becomes (one MVN op) stays accurate (max 5.7e-3, mean 4.7e-4). Same function to ~3e-5, but slower.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from dlnet_cli.errors import DlnetError

OPSET = 18
# bump when the exported graph changes for the same weights (cache key): 2 = the fused soft split's statistics
# without cancellation (law of total variance, per-pixel centring; dlnet_cli.models.ssmlp)
EXPORT_VERSION = 2
Kind = Literal["depth", "pose"]
INPUT_NAMES = {"depth": "images", "pose": "snippets"}
OUTPUT_NAMES = {"depth": "disparity", "pose": "poses"}


def cache_dir() -> Path:
    """The dlnet user cache folder: ``$DLNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/dlnet``, else ``~/.cache/dlnet``."""
    if os.environ.get("DLNET_CACHE_DIR"):
        return Path(os.environ["DLNET_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dlnet"


def input_channels(model: Any, kind: Kind) -> int:
    """Input channels of the ``kind`` network of ``model``: 3 (depth) or 3 x images per snippet (pose)."""
    if kind == "depth":
        return 3
    return 3 * (3 if getattr(model.cfg, "pose_input", "snippet") == "snippet" else 2)


def onnx_name(model: Any, kind: Kind, suffix: str = "") -> str:
    """The cache file name of the ``kind`` network of ``model`` (``suffix``: e.g. ``-int8`` for derived graphs)."""
    import torch

    cfg = model.cfg
    tv = torch.__version__.split("+")[0]
    return (f"{kind}-{cfg.variant}-{cfg.width}x{cfg.height}-{cfg.pose_input}-opset{OPSET}-v{EXPORT_VERSION}"
            f"-torch{tv}-{model.sha256[:20]}{suffix}.onnx")


@contextlib.contextmanager
def _soft_split(net: Any, fused: bool) -> Iterator[None]:
    """``net``'s SSMLP modules run fused (as built) or the reference soft split inside the block."""
    from dlnet_cli.models.ssmlp import SSMLP

    mods = [m for m in net.modules() if isinstance(m, SSMLP)]
    was = [m.fused for m in mods]
    for m in mods:
        m.fused = m.fused and fused
    try:
        yield
    finally:
        for m, f in zip(mods, was, strict=True):
            m.fused = f


def _graph(model: Any, kind: Kind):
    import torch
    from torch import nn

    net = model.depth_net if kind == "depth" else model.pose_net
    if net is None:
        raise DlnetError("the weights hold no pose network (depth-only weights); reconstruct and --gps need one")

    class Graph(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            out = self.net(x)
            return out[0] if kind == "depth" else out

    return Graph().eval()


def export_onnx(model: Any, kind: Kind, path: str | Path, fused: bool = True) -> Path:
    """Export the ``kind`` network of ``model`` (a :class:`~dlnet_cli.models.weights.LoadedModel`) to ``path``
    (ONNX, opset :data:`OPSET`, dynamic batch), atomically; ``fused=False``: the reference soft split (module
    docstring). The exporter's chatter is kept off stdout.

    Raises:
        DlnetError: the ONNX exporter packages (``onnx``, ``onnxscript``) are missing, or the export failed.
    """
    import torch

    from dlnet_cli.io.atomic import write_bytes

    for mod in ("onnx", "onnxscript"):
        try:
            __import__(mod)
        except ImportError:
            raise DlnetError(f"exporting to ONNX needs the {mod} package: pip install 'dlnet-cli[onnx]'") from None
    cfg = model.cfg
    x = torch.rand(2, input_channels(model, kind), cfg.height, cfg.width)
    batch = torch.export.Dim("batch", min=1, max=256)
    graph = _graph(model, kind)
    was_training = graph.net.training
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings(), _soft_split(graph.net, fused):
            warnings.simplefilter("ignore")
            prog = torch.onnx.export(graph, (x,), dynamo=True, opset_version=OPSET, verbose=False,
                                     input_names=[INPUT_NAMES[kind]], output_names=[OUTPUT_NAMES[kind]],
                                     dynamic_shapes=({0: batch},))
        data = prog.model_proto.SerializeToString()
    except DlnetError:
        raise
    except Exception as exc:  # the exporter raises many types; one line for the user
        raise DlnetError(f"ONNX export of the {kind} network failed: {str(exc).splitlines()[0][:200]}") from None
    finally:
        logger.setLevel(level)
        graph.net.train(was_training)
    write_bytes(path, data)
    return Path(path)


def cached_onnx(model: Any, kind: Kind, cache: str | Path | None = None, note: bool = True,
                fused: bool = True) -> Path:
    """The ONNX file of the ``kind`` network of ``model``: from the cache, else exported (once; a note on stderr,
    export takes ~25 s on 2 cores) and cached. Weights without a sha256 are exported to a temporary folder.
    ``fused=False``: the reference soft split (``-ref``), only where the model fuses it (else the same graph)."""
    fused = fused or not getattr(model.cfg, "fused_soft_split", False)
    if not getattr(model, "sha256", ""):
        tmp = Path(tempfile.mkdtemp(prefix="dlnet-onnx-"))
        return export_onnx(model, kind, tmp / f"{kind}.onnx", fused)
    folder = Path(cache) if cache is not None else cache_dir() / "onnx"
    path = folder / onnx_name(model, kind, "" if fused else "-ref")
    if path.is_file():
        return path
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create the cache folder {folder}: {exc.strerror or exc}") from None
    if note:
        sys.stderr.write(f"dlnet: exporting the {kind} network to ONNX (once per weights file): {path}\n")
    return export_onnx(model, kind, path, fused)
