"""io/atomic.py: atomic writes replace on success and leave nothing on failure; JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import atomic_path, write_json
from dlnet_cli.io.depthmaps import write_npy
from dlnet_cli.io.images import write_png
from dlnet_cli.io.trajectories import (
    write_trajectory_kitti,
)


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ---------------------------------------------------------------------------------------------------------- atomic


def test_atomic_path_replaces_on_success_and_cleans_up_on_error(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "a.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".png" and tmp != target
        tmp.write_bytes(b"one")
    assert target.read_bytes() == b"one"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"two, half written")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"one"  # old file untouched
    assert _names(target.parent) == ["a.png"]  # no temp file left


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_png(tmp_path / "x.png", np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError):
        write_trajectory_kitti(tmp_path / "t.txt", np.full((2, 4, 4), np.nan))
    with pytest.raises(TypeError):
        write_json(tmp_path / "r.json", {"bad": object()})
    with pytest.raises(DlnetError, match="nothing was written"), atomic_path(tmp_path / "n.txt"):
        pass
    assert _names(tmp_path) == []


def test_write_into_a_folder_path_is_a_user_error(tmp_path: Path) -> None:
    (tmp_path / "d.npy").mkdir()
    with pytest.raises(DlnetError, match="folder"):
        write_npy(tmp_path / "d.npy", np.zeros(3))


# ---------------------------------------------------------------------------------------------------------- images








# ----------------------------------------------------------------------------------------------------------- video






# ---------------------------------------------------------------------------------------------------- trajectories










# ------------------------------------------------------------------------------------------------------------ json


def test_write_json(tmp_path: Path) -> None:
    obj = {"version": "0.1", "scale": np.float32(1.5), "frames": np.int64(3), "K": np.eye(3), "out": tmp_path}
    write_json(tmp_path / "run.json", obj)
    text = (tmp_path / "run.json").read_text()
    assert text.startswith('{\n  "version"') and text.endswith("}\n")
    back = json.loads(text)
    assert back["scale"] == 1.5 and back["frames"] == 3 and back["K"][1] == [0, 1, 0] and back["out"] == str(tmp_path)


