"""`dlnet bench` smoke test (tiny resolution, 2 runs) and its error path."""

from __future__ import annotations

import json
import subprocess
import sys

from typer.testing import CliRunner

from dlnet_cli.cli.app import app


def test_bench_json_smoke():
    r = CliRunner().invoke(app, ["bench", "--runs", "2", "--json", "--threads", "1", "--height", "64", "--width", "64"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for net in ("depth", "pose"):
        for key in ("params", "ms", "baseline_ms", "ratio", "min_ms", "fps", "mb", "macs"):
            assert f"{net}.{key}" in out
        assert out[f"{net}.ratio"] > 0
    assert 0 < out["depth.params"] < out["depth.baseline_params"]
    assert "thop" in out["mac_counter"]


def test_bench_table_and_bf16():
    r = CliRunner().invoke(app, ["bench", "--runs", "1", "--threads", "1", "--height", "64", "--width", "64",
                                 "--dtype", "bf16", "--variant", "cl"])
    assert r.exit_code == 0, r.output
    assert "ratio" in r.output and "bf16" in r.output


def test_bench_bad_variant_is_one_line_error():
    p = subprocess.run([sys.executable, "-m", "dlnet_cli", "bench", "--variant", "XX", "--runs", "1"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "variant" in p.stderr
