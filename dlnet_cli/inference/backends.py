"""Inference backends of the depth and pose networks: eager PyTorch (``torch``), ONNX Runtime (``onnxruntime``) and
OpenVINO (``openvino``, extra ``dlnet-cli[openvino]``), at a precision ``fp32`` (default, same numbers on every
CPU), ``bf16`` (only where the CPU has it in hardware: avx512_bf16 / AMX; torch autocast, OpenVINO
``INFERENCE_PRECISION_HINT``) or ``int8`` (ONNX Runtime static quantisation, :mod:`dlnet_cli.inference.quantize`;
OpenVINO runs the same QDQ model with its own int8 kernels).

OpenVINO (tested with 2026.x) compiles the cached ONNX export on the CPU plugin with an explicit ``f32`` precision
hint for fp32: on AMX / avx512_bf16 CPUs the plugin's default is bf16, which would make ``--precision fp32`` silently
inexact. bf16 and int8 need the plugin to list ``BF16`` / ``INT8`` in ``OPTIMIZATION_CAPABILITIES``
(:func:`openvino_capabilities`), else a one-line error.

A backend net is a callable ``x (B, C, h, w) float32 torch tensor in [0, 1] -> output`` with the output of the
eager network (depth: ``{0: disparity (B, 1, h, w)}``; pose: ``(B, n - 1, 6)``), so that
:class:`~dlnet_cli.inference.predictor.NetworkDepth` / :class:`~dlnet_cli.inference.predictor.NetworkPose` run on
any backend unchanged (:func:`build_providers`).

``auto`` picks onnxruntime when it imports (fp32 / int8), else torch, and says which on stderr (one line).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dlnet_cli.errors import DlnetError

BACKENDS = ("auto", "torch", "onnxruntime", "openvino")
PRECISIONS = ("fp32", "bf16", "int8")
INSTALL = {
    "onnxruntime": "pip install 'dlnet-cli[onnx]' (onnxruntime, onnx, onnxscript)",
    "openvino": "pip install 'dlnet-cli[openvino]'",
}


def cpu_flags() -> set[str]:
    """The CPU feature flags of ``/proc/cpuinfo`` (empty where it cannot be read, e.g. not Linux)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def cpu_has_bf16(flags: set[str] | None = None) -> bool:
    """Whether the CPU computes bf16 in hardware (``avx512_bf16`` or AMX ``amx_bf16``), never emulated."""
    flags = cpu_flags() if flags is None else flags
    return bool({"avx512_bf16", "amx_bf16"} & flags)


def runtime_available(backend: str) -> bool:
    """Whether the runtime of ``backend`` imports (torch always does)."""
    if backend == "torch":
        return True
    try:
        __import__(backend)
        if backend == "onnxruntime":
            import onnx  # noqa: F401  (the exporter's packages too)
            import onnxscript  # noqa: F401
    except ImportError:
        return False
    return True


def openvino_capabilities() -> set[str]:
    """What OpenVINO's CPU plugin claims (``OPTIMIZATION_CAPABILITIES``: FP32, BF16, INT8, ...); empty if it fails."""
    try:
        import openvino as ov

        return {str(c).upper() for c in ov.Core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")}
    except Exception:  # a broken install or no CPU plugin: nothing claimed
        return set()


def resolve_backend(backend: str = "auto", precision: str = "fp32", flags: set[str] | None = None,
                    quiet: bool = False) -> str:
    """The concrete backend of ``backend`` / ``precision``, after checking both; ``auto`` prints its pick.

    Raises:
        DlnetError: an unknown name, a missing runtime (naming the install command), bf16 on a CPU without it in
            hardware, or a precision the backend does not run.
    """
    backend, precision = str(backend).lower(), str(precision).lower()
    if backend not in BACKENDS:
        raise DlnetError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if precision not in PRECISIONS:
        raise DlnetError(f"--precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "bf16" and not cpu_has_bf16(flags):
        raise DlnetError("--precision bf16 needs a CPU with bf16 in hardware (avx512_bf16 or AMX), which this one "
                         "lacks (it is never emulated): use --precision fp32")
    if backend == "auto":
        picked = "onnxruntime" if precision != "bf16" and runtime_available("onnxruntime") else "torch"
        if precision == "int8" and picked != "onnxruntime":
            raise DlnetError(f"--precision int8 needs ONNX Runtime: {INSTALL['onnxruntime']}")
        if not quiet:
            sys.stderr.write(f"dlnet: backend auto -> {picked} ({precision})\n")
        return picked
    if backend != "torch" and not runtime_available(backend):
        raise DlnetError(f"--backend {backend} needs {backend}: {INSTALL[backend]}")
    if precision == "int8" and backend == "torch":
        raise DlnetError("--precision int8 runs on --backend onnxruntime or openvino (or auto), not torch")
    if precision == "bf16" and backend == "onnxruntime":
        raise DlnetError("ONNX Runtime has no bf16 CPU kernels: use --backend torch or openvino for bf16")
    if backend == "openvino" and precision != "fp32" and precision.upper() not in openvino_capabilities():
        raise DlnetError(f"OpenVINO's CPU plugin does not offer {precision} on this machine "
                         f"(OPTIMIZATION_CAPABILITIES): use --precision fp32")
    return backend


class OrtNet:
    """An ONNX Runtime session as a backend net (see the module docstring); ``threads`` intra-op threads."""

    def __init__(self, path: str | Path, kind: str, threads: int | None = None) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads or 0)
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3
        self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        self.input = self.session.get_inputs()[0].name
        self.kind = kind

    def __call__(self, x: Any) -> Any:
        import numpy as np
        import torch

        out = self.session.run(None, {self.input: np.ascontiguousarray(x.detach().cpu().numpy(), np.float32)})[0]
        y = torch.from_numpy(out)
        return {0: y} if self.kind == "depth" else y


class OpenVinoNet:
    """An OpenVINO compiled model (read from the ONNX export) as a backend net; ``precision`` fp32 or bf16
    (``INFERENCE_PRECISION_HINT``), ``threads`` inference threads."""

    def __init__(self, path: str | Path, kind: str, threads: int | None = None, precision: str = "fp32") -> None:
        import openvino as ov

        # explicit f32: the CPU plugin's default on AMX / avx512_bf16 CPUs is bf16 (int8: the QDQ graph's
        # quantised Conv / MatMul run in int8, the rest in f32)
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": "bf16" if precision == "bf16" else "f32",
                                  "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        try:
            self.compiled = ov.Core().compile_model(str(path), "CPU", config)
        except Exception as exc:  # OpenVINO raises RuntimeError with a long trace text
            first = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
            raise DlnetError(f"OpenVINO could not compile {Path(path).name}: {first}") from None
        self.kind = kind

    def __call__(self, x: Any) -> Any:
        import numpy as np
        import torch

        out = self.compiled(np.ascontiguousarray(x.detach().cpu().numpy(), np.float32))[0]
        y = torch.from_numpy(np.asarray(out, np.float32))
        return {0: y} if self.kind == "depth" else y


class TorchBf16Net:
    """The eager network under CPU bf16 autocast (output cast back to float32)."""

    def __init__(self, net: Any) -> None:
        self.net = net

    def __call__(self, x: Any) -> Any:
        import torch

        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = self.net(x)
        return {k: v.float() for k, v in out.items()} if isinstance(out, dict) else out.float()


def make_net(model: Any, kind: str, backend: str, precision: str = "fp32", threads: int | None = None,
             cache: str | Path | None = None) -> Any:
    """The ``kind`` ("depth" / "pose") network of ``model`` on a concrete ``backend`` (:func:`resolve_backend`)."""
    net = model.depth_net if kind == "depth" else model.pose_net
    if backend == "torch":
        net = net.eval()
        return TorchBf16Net(net) if precision == "bf16" else net
    from dlnet_cli.inference.export import cached_onnx

    # OpenVINO bf16 runs the element-wise ops in bf16: the reference soft split (see dlnet_cli.inference.export)
    fused = not (backend == "openvino" and precision == "bf16")
    path = cached_onnx(model, kind, cache, fused=fused)  # type: ignore[arg-type]
    if precision == "int8":  # the same QDQ model on both runtimes
        from dlnet_cli.inference.quantize import cached_int8

        path = cached_int8(model, kind, path)  # type: ignore[arg-type]
    if backend == "openvino":
        return OpenVinoNet(path, kind, threads, precision)
    return OrtNet(path, kind, threads)


@dataclass
class BackendChoice:
    """What ``--backend`` / ``--precision`` / ``--threads`` resolved to (recorded in run.json)."""

    backend: str
    precision: str = "fp32"
    threads: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"backend": self.backend, "precision": self.precision, "threads": self.threads}


def choose(backend: str = "auto", precision: str = "fp32", threads: int | None = None) -> BackendChoice:
    """Check the options (:func:`resolve_backend`), set torch's thread count when ``threads`` is given."""
    if threads is not None and threads < 1:
        raise DlnetError(f"--threads must be at least 1, got {threads}")
    picked = resolve_backend(backend, precision)
    if threads is not None:
        import torch

        torch.set_num_threads(int(threads))
    return BackendChoice(picked, str(precision).lower(), threads)


def build_providers(model: Any, choice: BackendChoice, need_pose: bool, device: str = "cpu") -> tuple[Any, Any]:
    """``(depth provider, pose provider or None)`` of ``model`` on ``choice``'s backend."""
    from dlnet_cli.inference.predictor import NetworkDepth, NetworkPose

    if choice.backend != "torch" and device != "cpu":
        raise DlnetError(f"--backend {choice.backend} runs on the CPU; use --backend torch with --device {device}")
    args = (choice.backend, choice.precision, choice.threads)
    depth = NetworkDepth(model, device, net=None if choice.backend == "torch" and choice.precision == "fp32"
                         else make_net(model, "depth", *args))
    if not need_pose:
        return depth, None
    if model.pose_net is None:
        raise DlnetError("the weights hold no pose network (depth-only weights); reconstruct and --gps need one")
    pose = NetworkPose(model, device, net=None if choice.backend == "torch" and choice.precision == "fp32"
                       else make_net(model, "pose", *args))
    return depth, pose
