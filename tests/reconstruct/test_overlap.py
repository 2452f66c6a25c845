"""Overlap of decoding / fusion / writing with the networks (:mod:`dlnet_cli.reconstruct.overlap`): the helpers
keep order, hand errors over as the same object and leave no thread behind; ``run_reconstruct``, ``dlnet
reconstruct`` and ``dlnet depth`` write byte-identical outputs with and without overlap; an error of the source
or of the fusion mid-stream is the one-line error, with no output file and no thread left alive."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.errors import DlnetError
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.reconstruct import reconstruct_run
from dlnet_cli.reconstruct.overlap import (
    NetworkGate,
    OrderedWorker,
    Prefetcher,
    available_cores,
    single_threaded_opencv,
)
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig

TIMING_KEYS = ("seconds", "ms_per_frame")  # run.json's refinement block times itself too


def _helpers() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("dlnet-")]


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by relative path; run.json without its timing fields."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(folder))] = p.read_bytes()
    run = json.loads(out.pop("run.json"))
    assert isinstance(run["timings"].pop("overlap"), bool)
    run.pop("timings")
    for k in TIMING_KEYS:
        (run.get("refinement") or {}).pop(k, None)
    out["run.json"] = json.dumps(run, sort_keys=True).encode()
    return out


def test_prefetcher_keeps_order_and_hands_over_the_error_object():
    err = DlnetError("cannot read image f/000005.png (empty, corrupt or not an image)")
    closed = []

    def items():
        try:
            for i in range(8):
                if i == 5:
                    raise err
                yield i
        finally:
            closed.append(threading.current_thread().name)

    got = []
    with pytest.raises(DlnetError) as info:
        for x in Prefetcher(items(), depth=2, name="dlnet-test-read"):
            got.append(x)
    assert got == [0, 1, 2, 3, 4] and info.value is err
    assert closed == ["dlnet-test-read"] and _helpers() == []


def test_prefetcher_closed_early_stops_reading_ahead_and_joins():
    produced, closed = [], []

    def items():
        try:
            for i in range(1000):
                produced.append(i)
                yield i
        finally:
            closed.append(True)

    pre = Prefetcher(items(), depth=2, name="dlnet-test-read")
    it = iter(pre)
    assert [next(it), next(it)] == [0, 1]
    time.sleep(0.2)  # the thread runs ahead until the queue is full: 2 queued + 1 in hand at most
    assert len(produced) <= 2 + 2 + 1
    it.close()
    assert closed == [True] and _helpers() == []


def test_worker_runs_in_order_and_raises_its_error_at_the_next_hand_over():
    seen = []
    with OrderedWorker(seen.append, depth=3, name="dlnet-test-fuse") as w:
        for i in range(20):
            w.submit(i)
        w.drain()
    assert seen == list(range(20)) and _helpers() == []

    err = DlnetError("disk full")

    def fn(i):
        if i == 4:
            raise err
        seen.append(i)

    seen.clear()
    w = OrderedWorker(fn, depth=2, name="dlnet-test-fuse")
    with pytest.raises(DlnetError) as info:
        for i in range(100):
            w.submit(i)
        w.drain()
    w.close()
    assert info.value is err and seen == [0, 1, 2, 3] and _helpers() == []


def test_gate_pauses_the_helpers_while_a_network_runs():
    gate = NetworkGate(enabled=True)
    log = []

    def items():
        for i in range(3):
            log.append(("read", i))
            yield i

    w = OrderedWorker(lambda i: log.append(("fuse", i)), depth=4, name="dlnet-test-fuse", gate=gate)
    with gate.networks():
        pre = Prefetcher(items(), depth=4, name="dlnet-test-read", gate=gate)
        w.submit(1)
        w.submit(2)
        time.sleep(0.3)
        log.append(("network done", 0))
    assert list(pre) == [0, 1, 2]
    w.drain()
    assert log[0] == ("network done", 0) and sorted(log[1:]) == [("fuse", 1), ("fuse", 2), ("read", 0), ("read", 1),
                                                                  ("read", 2)]
    assert _helpers() == []
    # on by default only when the networks' threads cover every core
    assert NetworkGate.for_threads(available_cores()).enabled
    assert NetworkGate.for_threads(available_cores() - 1).enabled is (available_cores() == 1)


def test_single_threaded_opencv_restores_the_pool():
    import cv2

    n = cv2.getNumThreads()
    with single_threaded_opencv():
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == n


def _run_both(gt_drive, tmp_path, opts: dict, scale=None, source=None) -> tuple[Path, Path]:
    outs = []
    for overlap in (False, True):
        src, pre, dp, pp = gt_drive.providers()
        out = tmp_path / ("overlap" if overlap else "serial")
        s = run_reconstruct(source or src, pre, dp, pp, out, scale or ScaleConfig("gps", track=gt_drive.gps()),
                            ReconstructOptions(overlap=overlap, **opts))
        assert s["timings"]["overlap"] is overlap
        outs.append(out)
    assert _helpers() == []
    return outs[0], outs[1]


def test_outputs_identical_with_and_without_overlap(gt_drive, tmp_path):
    """GPS scale, refined poses (road plane too), mesh, --save-frames, batches of 4: every file byte for byte."""
    serial, overlapped = _run_both(gt_drive, tmp_path, dict(mesh=True, save_frames=True, voxel=0.2, batch_size=4),
                                   ScaleConfig("gps", track=gt_drive.gps(), camera_height=1.65))
    a, b = _files(serial), _files(overlapped)
    assert {"cloud.ply", "mesh.ply", "trajectory_tum.txt", "trajectory_kitti.txt", "frames/000019.png",
            "frames/depth/000019.npy", "preview_depth.png", "preview_bev.png"} <= set(a)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []
    run = json.loads(a["run.json"])
    assert run["frames"] == gt_drive.n and run["refinement"]["enabled"] and run["mesh"]["triangles"] > 0


def test_ctrl_c_writes_the_same_frames_with_and_without_overlap(gt_drive, tmp_path):
    outs = []
    for overlap in (False, True):
        src, pre, dp, pp = gt_drive.providers()

        def depth_then_interrupt(images, positions, dp=dp):
            if positions[0] >= 12:
                raise KeyboardInterrupt
            return dp(images, positions)

        out = tmp_path / str(overlap)
        with pytest.raises(KeyboardInterrupt):
            run_reconstruct(src, pre, depth_then_interrupt, pp, out, ScaleConfig("none"),
                            ReconstructOptions(batch_size=4, overlap=overlap))
        outs.append(_files(out))
    assert outs[0] == outs[1] and _helpers() == []
    assert 2 <= json.loads(outs[1]["run.json"])["frames"] < 12


def test_source_error_mid_stream_leaves_no_output_and_no_thread(gt_drive, tmp_path):
    def rgb(i):
        if i == 13:
            raise DlnetError("cannot read image drive/000013.png (empty, corrupt or not an image)")
        return gt_drive.rgb[i]

    for overlap in (True, False):
        src, pre, dp, pp = gt_drive.providers()
        out = tmp_path / str(overlap)
        with pytest.raises(DlnetError, match=r"^cannot read image drive/000013.png \(empty, corrupt"):
            run_reconstruct(ArraySource(rgb, fps=10.0, count=gt_drive.n), pre, dp, pp, out, ScaleConfig("none"),
                            ReconstructOptions(batch_size=4, overlap=overlap, save_frames=True))
        assert list(out.iterdir()) == [] and _helpers() == []


def test_fusion_error_mid_stream_leaves_no_output_and_no_thread(gt_drive, tmp_path, monkeypatch):
    fuse = reconstruct_run.Reconstruction.fuse

    def fuse_then_fail(self, res):
        if res.position == 9:
            raise DlnetError("fusion failed at frame 9")
        fuse(self, res)

    monkeypatch.setattr(reconstruct_run.Reconstruction, "fuse", fuse_then_fail)
    for overlap in (True, False):
        src, pre, dp, pp = gt_drive.providers()
        out = tmp_path / str(overlap)
        with pytest.raises(DlnetError, match="^fusion failed at frame 9$"):
            run_reconstruct(src, pre, dp, pp, out, ScaleConfig("none"),
                            ReconstructOptions(batch_size=4, overlap=overlap, save_frames=True))
        assert list(out.iterdir()) == [] and _helpers() == []


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> dict[str, Path]:
    """A short synthetic drive (10 frames, 256x96, video + frames) and tiny random-init LL weights (128x64)."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("overlap_cli")
    d = render_drive(base / "drive", frames=10, seed=4, size=(256, 96), progress=False)
    cfg = ModelConfig(height=64, width=128)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    return {"drive": d, "w": base / "w.safetensors", "base": base}


def test_cli_outputs_identical_with_no_overlap(drive, tmp_path):
    """The real command on a video with the networks: ``--no-overlap`` changes nothing but the timings."""
    d = drive["drive"]
    outs = []
    for extra in ([], ["--no-overlap"]):
        out = tmp_path / ("serial" if extra else "overlap")
        r = CliRunner().invoke(app, ["reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps",
                                     str(d / "gps.csv"), "--voxel", "0.3", "--mesh", "-o", str(out),
                                     "-w", str(drive["w"]), *extra])
        assert r.exit_code == 0, r.output + repr(r.exception)
        assert json.loads((out / "run.json").read_text())["timings"]["overlap"] is not bool(extra)
        outs.append(_files(out))
    assert sorted(outs[0]) == sorted(outs[1]) and "cloud.ply" in outs[0]
    assert [k for k in outs[0] if outs[0][k] != outs[1][k]] == []
    assert _helpers() == []


def test_cli_corrupt_frame_is_one_line_and_writes_nothing(drive, tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for p in sorted((drive["drive"] / "frames").glob("*.png")):
        (frames / p.name).write_bytes(p.read_bytes())
    (frames / "000006.png").write_bytes(np.arange(300, dtype=np.uint8).tobytes())  # corrupt mid-stream
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["reconstruct", str(frames), "-K", str(drive["drive"] / "K.txt"), "-o", str(out),
                                 "-w", str(drive["w"])])
    assert isinstance(r.exception, DlnetError), r.output + repr(r.exception)
    assert str(r.exception) == f"cannot read image {frames / '000006.png'} (empty, corrupt or not an image)"
    assert not out.exists() or list(out.iterdir()) == []
    assert _helpers() == []


def test_depth_cli_outputs_identical_with_no_overlap(drive, tmp_path):
    """``dlnet depth`` (every format, road-plane scale): ``--no-overlap`` changes nothing but the timings."""
    d = drive["drive"]
    outs = []
    for extra in ([], ["--no-overlap"]):
        out = tmp_path / ("serial" if extra else "overlap")
        r = CliRunner().invoke(app, ["depth", str(d / "video.mp4"), "-K", str(d / "K.txt"), "--camera-height", "1.65",
                                     "--format", "png,png16,npy,mp4", "-o", str(out), "-w", str(drive["w"]), *extra])
        assert r.exit_code == 0, r.output + repr(r.exception)
        outs.append(_files(out))
    assert {"depth.mp4", "npy/000009.npy", "color/000009.png", "png16/000009.png"} <= set(outs[0])
    assert sorted(outs[0]) == sorted(outs[1])
    assert [k for k in outs[0] if outs[0][k] != outs[1][k]] == []
    assert _helpers() == []
