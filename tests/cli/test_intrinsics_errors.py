"""Every command that reads intrinsics turns a bad intrinsics file into one stderr line and exit code 2.

`depth` and `reconstruct` are covered end to end (subprocess) in test_cli_depth_reconstruct.py; this runs the real
console entry point in-process for `train`, `depth` and `reconstruct`, with each bad file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dlnet_cli.cli.app import main

ROOT = Path(__file__).resolve().parents[2]
VIDEO = ROOT / "examples" / "drive" / "video.mp4"

BAD = {
    "empty": "",
    "2x3": "1 0 2\n0 1 2\n",
    "text": "hello world\n",
    "nan": "nan 500 320 240\n",
    "negative focal": "-500 500 128 48\n",
}


def _run_main(argv: list[str], monkeypatch, capsys) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["dlnet", *argv])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code, capsys.readouterr().err


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights

    cfg = ModelConfig(height=64, width=128)
    path = tmp_path_factory.mktemp("w") / "w.safetensors"
    save_weights(path, cfg, build_depth_net(cfg), build_pose_net(cfg))
    return path


@pytest.mark.parametrize("command", ["train", "depth", "reconstruct"])
@pytest.mark.parametrize("case", [*BAD, "missing"])
def test_bad_intrinsics_one_line_exit_2(command, case, weights, tmp_path, monkeypatch, capsys) -> None:
    k = tmp_path / "K.txt"
    if case != "missing":
        k.write_text(BAD[case])
    out = tmp_path / "out"
    argv = {
        "train": ["train", str(VIDEO), "-K", str(k), "--out", str(out), "--size", "128x64", "--max-steps", "1"],
        "depth": ["depth", str(VIDEO), "-K", str(k), "--camera-height", "1.65", "-w", str(weights), "-o", str(out)],
        "reconstruct": ["reconstruct", str(VIDEO), "-K", str(k), "-w", str(weights), "-o", str(out)],
    }[command]
    code, err = _run_main(argv, monkeypatch, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith("dlnet: error:"), err
    assert "K.txt" in lines[0]
    assert not out.exists() or not any(out.rglob("*"))
