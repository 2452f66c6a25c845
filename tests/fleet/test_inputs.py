"""`dlnet fleet`'s inputs (:mod:`dlnet_cli.fleet.inputs`, no Ray): folders, manifests, sidecars, names, and the
one-line errors for bad input before any work starts."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.fleet.inputs import collect_inputs
from dlnet_cli.fleet.run import plan_jobs
from dlnet_cli.reconstruct.request import ReconstructRequest


def _touch(path: Path, text: str = "x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_manifest_with_relative_paths_and_per_video_values(tmp_path):
    m = tmp_path / "lists" / "fleet.csv"
    _touch(tmp_path / "lists" / "cams" / "a.mp4")
    _touch(tmp_path / "lists" / "cams" / "a_K.txt")
    _touch(tmp_path / "gps" / "a.gpx")
    _touch(tmp_path / "b" / "video.mp4")
    _touch(m, "video,intrinsics,gps,gps_offset,camera_height,fov,name\n"
              "cams/a.mp4,cams/a_K.txt,../gps/a.gpx,-3.5,1.4,,front\n"
              f"{tmp_path / 'b' / 'video.mp4'},,,,,90,\n")
    items = collect_inputs([m])
    a, b = items
    assert a.video == tmp_path / "lists" / "cams" / "a.mp4" and a.name == "front"
    assert a.intrinsics == tmp_path / "lists" / "cams" / "a_K.txt"
    assert a.gps == tmp_path / "lists" / ".." / "gps" / "a.gpx"
    assert (a.gps_offset, a.camera_height, a.fov) == (-3.5, 1.4, None)
    assert b.name == "video" and b.fov == 90.0 and b.intrinsics is None and b.origin.endswith("fleet.csv:3")
    # the shared options fill in what a row does not say; a row's own fov replaces a shared -K
    shared = ReconstructRequest(input=Path("."), intrinsics=_touch(tmp_path / "shared_K.txt"), camera_height=1.65)
    ja, jb = plan_jobs(items, shared, tmp_path / "out")
    assert ja.request.intrinsics == (tmp_path / "lists" / "cams" / "a_K.txt").resolve()
    assert ja.request.camera_height == 1.4 and ja.request.gps_offset == -3.5
    assert ja.request.gps == (tmp_path / "gps" / "a.gpx").resolve()
    assert jb.request.intrinsics is None and jb.request.fov == 90.0 and jb.request.camera_height == 1.65
    assert ja.request.out == (tmp_path / "out" / "front").resolve() and ja.request.input.is_absolute()


def test_jsonl_manifest(tmp_path):
    _touch(tmp_path / "x.mp4")
    m = _touch(tmp_path / "m.jsonl", '{"video": "x.mp4", "camera_height": 1.5}\n\n')
    (item,) = collect_inputs([m])
    assert item.video == tmp_path / "x.mp4" and item.camera_height == 1.5 and item.name == "x"


def test_sidecars_without_a_manifest(tmp_path):
    # beside the video: drive.K.txt, drive.gps.*; else the folder's K.txt / gps.* when it holds one video
    _touch(tmp_path / "many" / "a.mp4")
    _touch(tmp_path / "many" / "a.K.txt")
    _touch(tmp_path / "many" / "a.gps.nmea")
    _touch(tmp_path / "many" / "b.mp4")
    _touch(tmp_path / "many" / "K.txt")  # not b's: the folder holds two videos
    _touch(tmp_path / "one" / "video.mp4")
    _touch(tmp_path / "one" / "K.txt")
    _touch(tmp_path / "one" / "gps.csv")
    _touch(tmp_path / "one" / "frames" / "000000.png")  # a video's frames, not an input
    _touch(tmp_path / "seqs" / "s1" / "000000.png")
    _touch(tmp_path / "seqs" / "s1" / "K.txt")
    _touch(tmp_path / "seqs" / "s2" / "000000.png")
    _touch(tmp_path / "seqs" / "s2.K.txt")
    items = {it.name: it for it in collect_inputs([tmp_path])}
    assert sorted(items) == ["a", "b", "s1", "s2", "video"]
    assert items["a"].intrinsics == tmp_path / "many" / "a.K.txt" and items["a"].gps == tmp_path / "many" / "a.gps.nmea"
    assert items["b"].intrinsics is None and items["b"].gps is None
    one, s1 = items["video"], items["s1"]
    assert one.intrinsics == tmp_path / "one" / "K.txt" and one.gps == tmp_path / "one" / "gps.csv"
    assert s1.video == tmp_path / "seqs" / "s1" and s1.intrinsics == tmp_path / "seqs" / "s1" / "K.txt"
    assert items["s2"].intrinsics == tmp_path / "seqs" / "s2.K.txt"
    # a folder of images (and no video) is one sequence
    (seq,) = collect_inputs([tmp_path / "seqs" / "s1"])
    assert seq.video == tmp_path / "seqs" / "s1"


def test_same_stem_in_different_folders_gets_distinct_stable_names(tmp_path):
    for p in ("x/cam/drive.mp4", "y/cam/drive.mp4", "y/other/drive.mp4", "z/solo.mp4"):
        _touch(tmp_path / "root" / p)
    names = [it.name for it in collect_inputs([tmp_path / "root"])]
    assert names == ["x_cam_drive", "y_cam_drive", "other_drive", "solo"]
    assert [it.name for it in collect_inputs([tmp_path / "root"])] == names  # stable
    assert len(set(names)) == len(names)


def _fleet_main(argv: list[str], monkeypatch, capsys) -> tuple[int, str]:
    from dlnet_cli.cli.app import main

    monkeypatch.setattr(sys, "argv", ["dlnet", "fleet", *argv])
    with pytest.raises(SystemExit) as e:
        main()
    return e.value.code, capsys.readouterr().err


@pytest.mark.parametrize("case", ["empty_folder", "missing_column", "missing_file", "same_name", "bad_number"])
def test_bad_input_is_one_line_before_any_work(case, tmp_path, monkeypatch, capsys):
    pytest.importorskip("ray")
    _touch(tmp_path / "v1.mp4")
    _touch(tmp_path / "v2.mp4")
    arg = {
        "empty_folder": lambda: (tmp_path / "empty").mkdir() or tmp_path / "empty",
        "missing_column": lambda: _touch(tmp_path / "m.csv", "path,name\nv1.mp4,a\n"),
        "missing_file": lambda: _touch(tmp_path / "m.csv", "video,intrinsics\nv1.mp4,nope_K.txt\n"),
        "same_name": lambda: _touch(tmp_path / "m.jsonl", '{"video": "v1.mp4", "name": "a"}\n'
                                    '{"video": "v2.mp4", "name": "a"}\n'),
        "bad_number": lambda: _touch(tmp_path / "m.csv", "video,camera_height\nv1.mp4,-2\n"),
    }[case]()
    expect = {"empty_folder": "holds no videos", "missing_column": "no 'video' column",
              "missing_file": "nope_K.txt does not exist", "same_name": "named 'a'",
              "bad_number": "camera_height must be a positive number"}[case]
    out = tmp_path / "out"
    code, err = _fleet_main([str(arg), "-o", str(out)], monkeypatch, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("dlnet: error:"), err
    assert expect in lines[0]
    assert not out.exists()  # nothing written, no cluster started


def test_direct_errors():
    with pytest.raises(DlnetError, match="does not exist"):
        collect_inputs([Path("/nonexistent/drive.mp4")])
    with pytest.raises(DlnetError, match="no INPUTS"):
        collect_inputs([])
