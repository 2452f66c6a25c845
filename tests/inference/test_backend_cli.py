"""``dlnet depth --backend onnxruntime|openvino|auto`` through the CLI (bundled weights, 3 frames of the example
drive): the same files and shapes as ``--backend torch``, depth within the measured tolerance, run.json records the
backend, ``auto`` says which it picked. Exports go to a module temporary ``DLNET_CACHE_DIR``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

VIDEO = Path(__file__).resolve().parents[2] / "examples" / "drive" / "video.mp4"
# measured max relative depth difference vs torch fp32 on these 3 frames: onnxruntime 3.0e-4, openvino 6.7e-5
RTOL = 1e-3


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("dlnet-cache")


def _depth(out: Path, backend: str, cache: Path, monkeypatch) -> tuple[dict[str, np.ndarray], dict, str]:
    """``(npy files by name, run.json, stderr)`` of ``dlnet depth`` on ``backend``."""
    import torch

    monkeypatch.setenv("DLNET_CACHE_DIR", str(cache))
    threads = torch.get_num_threads()
    try:
        r = CliRunner().invoke(app, ["depth", str(VIDEO), "-o", str(out), "--format", "npy", "--max-frames", "3",
                                     "--backend", backend, "--threads", "2"])
    finally:
        torch.set_num_threads(threads)  # --threads sets torch's for the process
    assert r.exit_code == 0, r.output + repr(r.exception)
    files = {p.name: np.load(p) for p in sorted((out / "npy").glob("*.npy"))}
    return files, json.loads((out / "run.json").read_text()), r.stderr


@pytest.fixture(scope="module")
def torch_run(tmp_path_factory, cache) -> dict[str, np.ndarray]:
    mp = pytest.MonkeyPatch()
    try:
        files, run, _ = _depth(tmp_path_factory.mktemp("torch"), "torch", cache, mp)
    finally:
        mp.undo()
    assert run["inference"]["backend"] == "torch" and len(files) == 3
    return files


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_depth_cli_backend_matches_torch(backend, torch_run, cache, tmp_path, monkeypatch):
    pytest.importorskip(backend)
    files, run, _ = _depth(tmp_path / backend, backend, cache, monkeypatch)
    assert run["inference"] == {"backend": backend, "precision": "fp32", "threads": 2}
    assert sorted(files) == sorted(torch_run)
    for name, ref in torch_run.items():
        got = files[name]
        assert got.shape == ref.shape == (128, 416) and got.dtype == ref.dtype
        np.testing.assert_array_equal(got > 0, ref > 0)
        np.testing.assert_allclose(got, ref, rtol=RTOL, atol=0, err_msg=f"{backend} {name}")


def test_depth_cli_auto_says_what_it_picked(cache, tmp_path, monkeypatch):
    files, run, err = _depth(tmp_path / "auto", "auto", cache, monkeypatch)
    assert "dlnet: backend auto -> onnxruntime (fp32)" in err
    assert run["inference"]["backend"] == "onnxruntime" and len(files) == 3
