"""Fixtures of the training tests: a tiny network, a textured image sequence, ``dlnet`` in a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

TINY = {"height": 32, "width": 64, "c": 2.0, "heads": 4, "linformer_k": 8}
TINY_OPTS = ["--size", "64x32", "--model-opt", "c=2", "--model-opt", "heads=4", "--model-opt", "linformer_k=8"]
SEQUENCE_K = "40 0 47.5\n0 40 31.5\n0 0 1\n"


@pytest.fixture
def tiny() -> dict:
    """ModelConfig fields of a network small enough for CPU tests (64x32)."""
    return dict(TINY)


@pytest.fixture
def tiny_opts() -> list[str]:
    """The same network as ``dlnet train`` options."""
    return list(TINY_OPTS)


def _sequence(path: Path, n: int = 8, w: int = 96, h: int = 64, seed: int = 0) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((h, w + 4 * n, 3)) * 255).astype(np.uint8), (5, 5), 0)
    for i in range(n):
        cv2.imwrite(str(path / f"{i:06d}.png"), base[:, 2 * i : 2 * i + w])
    (path / "K.txt").write_text(SEQUENCE_K)
    return path


@pytest.fixture
def make_sequence() -> Callable[..., Path]:
    """``make_sequence(path, n=8, w=96, h=64, seed=0)``: a panning random texture as PNG files, with a K.txt."""
    return _sequence


# `python -m dlnet_cli` with the cyclic garbage collector off: what is left to the collector is then never collected
# before exit (deterministically, not depending on when the collector happens to run)
_NO_GC = "import gc, runpy; gc.disable(); runpy.run_module('dlnet_cli', run_name='__main__', alter_sys=True)"


def _dlnet(*args: str, cwd: Path, timeout: float = 300, gc: bool = True) -> subprocess.CompletedProcess:
    """``python -m dlnet_cli ARGS`` in its own session; on timeout the whole process group (workers too) is killed
    and the test fails, rather than the test run hanging."""
    env = dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="1000")  # COLUMNS: rich does not wrap the last line
    cmd = [sys.executable, *(["-m", "dlnet_cli"] if gc else ["-c", _NO_GC]), *args]
    with subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as p:
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out, err = p.communicate()
            pytest.fail(f"`dlnet {' '.join(args)}` did not exit within {timeout:g} s\nstdout: {out}\nstderr: {err}")
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


@pytest.fixture
def run_dlnet() -> Callable[..., subprocess.CompletedProcess]:
    """``run_dlnet(*args, cwd=..., timeout=300, gc=True)``: the real command in a subprocess (fails the test on a
    hang); ``gc=False`` runs it with the cyclic garbage collector disabled."""
    return _dlnet
