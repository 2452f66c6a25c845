"""int8 post-training static quantisation of the exported networks (ONNX Runtime ``quantize_static``, QDQ format,
int8 weights per channel, int8 activations), calibrated on synthetic frames of a training-seed drive (never an
evaluation seed: :class:`~dlnet_cli.synth.SynthDrive` seeds >= 1000 are held out). Cached beside the fp32 export.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dlnet_cli.errors import DlnetError

CALIB_SEED = 7  # a training seed
CALIB_FRAMES = 24
OP_TYPES = ("Conv", "MatMul")  # LayerNorm, softmax, GELU and the soft-split statistics stay fp32


def calibration_frames(width: int, height: int, frames: int = CALIB_FRAMES, seed: int = CALIB_SEED) -> np.ndarray:
    """``(frames, height, width, 3)`` uint8 frames of a synthetic drive at the model's resolution."""
    from dlnet_cli.synth import SynthDrive

    drive = SynthDrive(seed, frames=frames, size=(width, height))
    return np.stack([drive.render(i)[0] for i in range(frames)])


def calibration_inputs(model: Any, kind: str, frames: np.ndarray) -> list[np.ndarray]:
    """Network inputs ``(1, C, h, w)`` float32 in [0, 1] of ``frames (N, h, w, 3)`` uint8: single images (depth)
    or consecutive snippets of 3 (pairs for a pairwise pose network)."""
    x = frames.astype(np.float32).transpose(0, 3, 1, 2) / np.float32(255.0)  # (N, 3, h, w)
    if kind == "depth":
        return [x[i:i + 1] for i in range(len(x))]
    n = 3 if getattr(model.cfg, "pose_input", "snippet") == "snippet" else 2
    return [x[i:i + n].reshape(1, 3 * n, *x.shape[2:]) for i in range(len(x) - n + 1)]


def quantize_int8(fp32_path: str | Path, out_path: str | Path, inputs: list[np.ndarray]) -> Path:
    """Static int8 quantisation of the ONNX model ``fp32_path`` calibrated (MinMax) on ``inputs``; atomic write.

    Raises:
        DlnetError: ONNX Runtime's quantisation tools are missing.
    """
    try:
        from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    except ImportError:
        raise DlnetError("int8 needs ONNX Runtime: pip install 'dlnet-cli[onnx]'") from None
    import onnxruntime as ort

    from dlnet_cli.io.atomic import atomic_path

    name = ort.InferenceSession(str(fp32_path), providers=["CPUExecutionProvider"]).get_inputs()[0].name

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter(inputs)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self.it, None)
            return None if x is None else {name: x}

    out_path = Path(out_path)
    with tempfile.TemporaryDirectory(prefix="dlnet-int8-") as tmp, atomic_path(out_path) as dst:
        q = Path(tmp) / "q.onnx"
        quantize_static(str(fp32_path), str(q), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        op_types_to_quantize=list(OP_TYPES))
        dst.write_bytes(q.read_bytes())
    return out_path


def cached_int8(model: Any, kind: str, fp32_path: str | Path) -> Path:
    """The int8 model beside the fp32 export ``fp32_path`` (``*-int8.onnx``): cached, else calibrated now."""
    fp32_path = Path(fp32_path)
    path = fp32_path.with_name(fp32_path.stem + "-int8.onnx")
    if path.is_file():
        return path
    sys.stderr.write(f"dlnet: quantising the {kind} network to int8 (calibration on synthetic frames): {path}\n")
    frames = calibration_frames(model.cfg.width, model.cfg.height)
    return quantize_int8(fp32_path, path, calibration_inputs(model, kind, frames))
