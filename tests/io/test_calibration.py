"""`dlnet calibrate` on the shared Udacity chessboards, and its user errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.errors import DlnetError
from dlnet_cli.io.calibration import calibrate_chessboard, parse_pattern
from dlnet_cli.io.intrinsics import load_intrinsics

# plain OpenCV calibration of the boards it detects (reference values): RMS 1.00 px, fx 1156, fy 1151, cx 671, cy 389
REFERENCE = {"fx": 1156.0, "fy": 1151.0, "cx": 671.0, "cy": 389.0}
ODD_SIZE = {"calibration7.jpg", "calibration15.jpg"}  # 1281x721
NO_BOARD = {"calibration1.jpg", "calibration4.jpg", "calibration5.jpg"}


@pytest.fixture(scope="module")
def boards(data_dir: Path) -> Path:
    return data_dir / "udacity-calibration" / "chessboards"


def _check_reference(intr) -> None:
    for name, ref in REFERENCE.items():
        assert getattr(intr, name) == pytest.approx(ref, abs=5.0), name


def test_calibrate_library_on_shared_chessboards(boards: Path) -> None:
    images = sorted(boards.glob("*.jpg"))
    seen = []
    result = calibrate_chessboard(images, (9, 6), square=0.025, on_image=seen.append)
    assert len(seen) == len(images) == 20
    assert result.rms < 1.5
    assert result.image_size == (1280, 720)
    assert len(result.used) == 15
    reasons = {p.name: reason for p, reason in result.rejected}
    assert set(reasons) == ODD_SIZE | NO_BOARD
    for name in ODD_SIZE:
        assert "1281x721" in reasons[name]
    for name in NO_BOARD:
        assert "no 9x6 chessboard" in reasons[name]
    intr = result.intrinsics
    _check_reference(intr)
    assert intr.size == (1280, 720) and len(intr.dist) == 5
    assert all(err < 1.5 for _, err in result.used)


def test_calibrate_cli_writes_intrinsics(boards: Path, tmp_path: Path) -> None:
    out = tmp_path / "cam" / "K.txt"
    result = CliRunner().invoke(
        app, ["calibrate", str(boards), "--pattern", "9x6", "--square", "0.025", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "RMS reprojection error" in result.output
    assert "used 15 of 20 images" in result.output
    for name in ODD_SIZE | NO_BOARD:
        assert name in result.output
    assert "1281x721" in result.output
    text = out.read_text()
    assert text.splitlines()[-1].startswith("dist ")
    intr = load_intrinsics(out, (1280, 720))  # every command reads this file
    _check_reference(intr)
    assert intr.dist is not None and len(intr.dist) == 5


def test_calibrate_needs_three_usable_images(boards: Path) -> None:
    with pytest.raises(DlnetError, match="only 2 of 3 images"):
        calibrate_chessboard([boards / n for n in ("calibration1.jpg", "calibration2.jpg", "calibration3.jpg")], (9, 6))
    with pytest.raises(DlnetError, match="no calibration images"):
        calibrate_chessboard([], (9, 6))


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dlnet_cli", "calibrate", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        ("no_images", "no calibration images"),
        ("bad_pattern", "must look like 9x6"),
        ("too_few", "only 1 of 2 images"),
        ("missing_files", "could be read"),
        ("empty_folder", "holds no images"),
    ],
)
def test_calibrate_errors_exit_2_with_one_line(boards: Path, tmp_path: Path, case: str, expected: str) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    args = {
        "no_images": [],
        "bad_pattern": [str(boards), "--pattern", "nine-by-six"],
        "too_few": [str(boards / "calibration1.jpg"), str(boards / "calibration2.jpg")],
        "missing_files": [str(tmp_path / "a.jpg"), str(tmp_path / "b.jpg"), str(tmp_path / "c.jpg")],
        "empty_folder": [str(empty)],
    }[case]
    proc = _run([*args, "-o", str(tmp_path / "K.txt")], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert not (tmp_path / "K.txt").exists()


def test_parse_pattern() -> None:
    assert parse_pattern("9x6") == (9, 6) and parse_pattern(" 7 X 5 ") == (7, 5)
    for bad in ("9", "9x", "axb", "1x6", "9x6x2", ""):
        with pytest.raises(DlnetError):
            parse_pattern(bad)
