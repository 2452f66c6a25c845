"""A regular (non-editable) install works: the wheel carries the bundled weights and the KITTI split lists, and
``dlnet depth`` runs from an empty folder with them."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the dlnet wheel installed (no editable link); its dependencies are this environment's (a
    ``.pth`` line), so no download is needed."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy, so the build leaves no build/ folder in the checkout
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "out", "runs",
                                                             "__pycache__", ".pytest_cache", ".ruff_cache"))
    build = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"),
                  str(src)], cwd=tmp)
    assert build.returncode == 0, build.stderr[-2000:]
    (wheel,) = (tmp / "dist").glob("dlnet_cli-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "dlnet_cli/bundled_weights/dlnet-ll-416x128.safetensors" in names
    assert "dlnet_cli/io/kitti_splits/eigen/test_files.txt" in names
    venv = tmp / "venv"
    assert _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp).returncode == 0
    py = venv / "bin" / "python"
    purelib = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(_run([str(py), "-c", purelib], cwd=tmp).stdout.strip())
    (site / "dlnet-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    inst = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(wheel)],
                cwd=tmp)
    assert inst.returncode == 0, inst.stderr[-2000:]
    return venv


@pytest.mark.slow
def test_wheel_runs_depth_from_an_empty_folder(wheel_venv: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    dlnet = wheel_venv / "bin" / "dlnet"
    res = _run([str(dlnet), "depth", str(REPO / "examples" / "drive" / "video.mp4"), "-o", "out", "--format", "npy",
                "--max-frames", "3"], cwd=empty)
    assert res.returncode == 0, res.stderr[-2000:]
    run = json.loads((empty / "out" / "run.json").read_text())
    weights = Path(run["weights"]["path"])
    assert weights.name == "dlnet-ll-416x128.safetensors" and wheel_venv in weights.parents  # not the checkout's
    depth = np.load(empty / "out" / "npy" / "000000.npy")
    assert depth.shape == (128, 416) and np.isfinite(depth).all() and (depth > 0).all()


@pytest.mark.slow
def test_wheel_finds_the_shipped_kitti_splits(wheel_venv: Path, tmp_path: Path) -> None:
    code = "from dlnet_cli.io.kitti import find_split_file; print(find_split_file('eigen', '/nonexistent'))"
    res = _run([str(wheel_venv / "bin" / "python"), "-c", code], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    path = Path(res.stdout.strip())
    assert wheel_venv in path.parents and len(path.read_text().splitlines()) == 697
