"""synth v2 camera, lens, light and sensor: K.txt / meta read back by the tool, the distortion round trip through the
tool's own undistortion, masks, exact GT under the random camera, closed-form shadows / haze, determinism, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.cli.synth import world_spec
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.projection import backproject
from dlnet_cli.inference.preprocess import Preprocessor, undistort_maps
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.io.trajectories import read_trajectory_kitti
from dlnet_cli.synth import GENERATOR_VERSION, SynthDrive, render_drive
from dlnet_cli.synth.camera import build_camera, distortion_maps
from dlnet_cli.synth.light import Light, ShadowMap, haze, lit, mover_shadow_masks
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.scene import BOX, M_HEDGE, Prim, Scene
from dlnet_cli.synth.sensor import Sensor
from dlnet_cli.synth.spec import WorldSpec

MINE = WorldSpec(camera=True, distortion=True, light=True, sensor=True)  # the v1 street seen by the v2 camera


def _read(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    assert img is not None, path
    return img


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, SynthDrive]:
    out = tmp_path_factory.mktemp("v2") / "drive"
    render_drive(out, frames=3, seed=7, size=(160, 64), progress=False, spec=MINE)
    return out, SynthDrive(seed=7, frames=3, size=(160, 64), spec=MINE)


def test_k_txt_fov_and_dist_read_back_by_the_tool(written) -> None:
    out, drive = written
    cam = drive.camera
    intr = load_intrinsics(out / "K.txt", (160, 64))
    assert np.array_equal(intr.K, cam.K_lens) and intr.dist == cam.dist and intr.has_distortion
    fov = math.degrees(2 * math.atan(80.0 / intr.fx))
    meta = json.loads((out / "meta.json").read_text())
    assert 40.0 <= fov <= 110.0 and meta["camera"]["fov_deg"] == pytest.approx(fov, abs=1e-9)
    # the ground truth's K is exactly the undistorted camera the tool makes from K.txt
    assert np.array_equal(undistort_maps(intr)[2].K, np.array(meta["K"])) and np.array_equal(drive.K, meta["K"])
    assert meta["generator"] == GENERATOR_VERSION == "dlnet-synth 2" and meta["scene"] == "street"
    assert meta["spec"]["distortion"] and meta["camera"]["dist"] == list(cam.dist)
    assert 1.2 <= meta["camera_height"] == meta["camera"]["height_m"] == drive.height <= 2.5
    assert meta["light"]["mode"] == drive.look.light.mode and meta["sensor"]["jpeg_quality"][0] >= 40
    poses = read_trajectory_kitti(out / "gt" / "poses_kitti.txt")
    assert np.allclose(poses[0], np.eye(4)) and np.allclose(poses, drive.trajectory(), atol=1e-9)


def test_masks_and_ids_files(written) -> None:
    out, _ = written
    for i in range(3):
        depth = np.load(out / "gt" / "depth" / f"{i:06d}.npy")
        sky = _read(out / "gt" / "sky" / f"{i:06d}.png")
        assert sky.dtype == np.uint8 and set(np.unique(sky)) <= {0, 255} and 0 < (sky == 255).mean() < 1
        assert np.array_equal(sky == 255, depth == 0)  # nothing is drawn beyond zfar: depth 0 is exactly the sky
        assert not _read(out / "gt" / "moving" / f"{i:06d}.png").any()  # no traffic in this world
        assert _read(out / "gt" / "ids" / f"{i:06d}.png").dtype == np.uint16


def test_distortion_round_trip_through_the_tool() -> None:
    drive = SynthDrive(seed=3, frames=2, size=(208, 64), spec=WorldSpec(camera=True, distortion=True))
    fr = drive.render_frame(1)
    cam = drive.camera
    from dlnet_cli.geometry.camera import Intrinsics

    intr = Intrinsics(cam.K_lens[0, 0], cam.K_lens[1, 1], cam.K_lens[0, 2], cam.K_lens[1, 2], 208, 64, cam.dist)
    pre = Preprocessor((208, 64), (208, 64), intr, no_crop=True)
    assert np.array_equal(pre.K_in.K, drive.K)
    inner = (slice(6, -6), slice(20, -20))
    raw = np.abs(fr.rgb.astype(int) - fr.clean)[inner].mean()
    err = np.abs(pre.undistort(fr.rgb).astype(int) - fr.clean)[inner].mean()
    assert raw > 8.0 and err < 3.5 and err < 0.25 * raw, (raw, err)


def test_distortion_maps_invert_opencv_projection() -> None:
    cam = build_camera(3, (208, 64), 1.65, True, True)
    mx, my = distortion_maps(cam, (208, 64))
    v, u = np.mgrid[0:64:7, 0:208:11]
    und = np.stack([mx[v, u], my[v, u]], -1).reshape(-1, 2).astype(np.float64)
    rays = np.concatenate([(und - cam.K[:2, 2]) / np.diag(cam.K)[:2], np.ones((len(und), 1))], 1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.K_lens, np.asarray(cam.dist))
    assert np.abs(back.reshape(-1, 2) - np.stack([u.ravel(), v.ravel()], -1)).max() < 1e-3


def test_random_camera_ranges_and_road_at_drawn_height() -> None:
    for seed in range(6):
        cam = build_camera(seed, (400, 100), 1.65, True, False)
        assert 40.0 <= cam.fov_deg(400) <= 110.0 and 1.2 <= cam.height <= 2.5
        assert abs(cam.K[0, 2] - 200) <= 12 and abs(cam.K[1, 2] - 50) <= 3 and cam.dist is None
        assert math.radians(-2) <= cam.pitch <= math.radians(4) and abs(cam.roll) <= math.radians(1.5)
    drive = SynthDrive(seed=4, frames=3, size=(208, 64), spec=WorldSpec(camera=True))
    T0 = drive.pose(0)
    assert not np.allclose(T0, np.eye(4)) and np.allclose(drive.trajectory()[0], np.eye(4))
    _, depth = drive.render(0)
    pts = backproject(
        torch.from_numpy(depth.astype(np.float64))[None, None], torch.linalg.inv(torch.from_numpy(drive.K))[None]
    )[0]
    road = pts[:, -6:, 94:114].reshape(3, -1).numpy()  # bottom center: the road in front of the car
    y_world = (T0[:3, :3] @ road)[1]
    assert np.abs(y_world - drive.height).max() < 1e-3


@pytest.mark.parametrize("seed", [1, 12])
def test_gt_warp_with_v2_camera_and_light(seed: int, gt_warp_error) -> None:
    drive = SynthDrive(seed=seed, frames=6, size=(208, 64), spec=MINE)
    P = drive.trajectory()
    a, b = drive.render_frame(3), drive.render_frame(4)
    err, frac = gt_warp_error(a.clean, a.depth, b.clean, np.linalg.inv(P[4]) @ P[3], drive.K)
    assert err < 0.03 and frac > 0.5, (err, frac)
    assert np.array_equal(a.sky, a.depth == 0) and a.sky.any() and not a.sky.all()


def test_sensor_changes_rgb_only_and_is_deterministic() -> None:
    base = WorldSpec(camera=True, distortion=True, light=True)
    off = SynthDrive(seed=5, frames=4, size=(128, 48), spec=base)
    on = SynthDrive(seed=5, frames=4, size=(128, 48), spec=MINE)
    f0, f1 = off.render_frame(2), on.render_frame(2)
    assert np.array_equal(f0.clean, f1.clean) and np.array_equal(f0.depth, f1.depth)
    assert np.array_equal(f0.sky, f1.sky) and np.array_equal(on.K, off.K) and np.allclose(on.poses(), off.poses())
    assert np.abs(f1.rgb.astype(int) - f0.rgb).mean() > 1.0
    again = SynthDrive(seed=5, frames=4, size=(128, 48), spec=MINE)
    for i in (0, 1):
        again.render_frame(i)
    assert np.array_equal(again.render_frame(2).rgb, f1.rgb)  # any frame alone or in sequence
    v1 = SynthDrive(seed=5, frames=4, size=(128, 48))
    assert np.array_equal(v1.render_frame(2).rgb, v1.render(2)[0])  # v1: rgb is the clean render


def test_sensor_settings_smooth_and_blur_identity() -> None:
    s = Sensor(3, fps=10.0)
    gains = np.array([s.settings(i / 10)[0] for i in range(100)])
    gammas = np.array([s.settings(i / 10)[1] for i in range(100)])
    assert np.abs(np.diff(gains, axis=0) / gains[:-1]).max() < 0.03 and np.ptp(gammas) < 0.1
    assert 40 <= s.quality[0] <= s.quality[1] <= 90 and 0 < s.exposure_frac <= 0.5
    img = (np.random.default_rng(0).random((32, 64, 3)) * 255).astype(np.uint8)
    depth = np.full((32, 64), 5.0, np.float32)
    K = np.array([[40.0, 0, 32], [0, 40.0, 16], [0, 0, 1]])
    assert s.blur(img, depth, K, np.eye(4)) is img  # no motion, no blur
    s.exposure_frac = 0.5
    fwd = np.eye(4)
    fwd[2, 3] = -2.0  # 2 m forward: 8 to 13 px of flow at the image border
    assert np.abs(s.blur(img, depth, K, fwd).astype(int) - img).mean() > 5


def test_path_mount_offsets_closed_form() -> None:
    path = RoadPath(np.random.default_rng(0), 50.0)
    assert path.angles(0.0) == (0.0, 0.0, 0.0)
    wob = ((0.01, [(1.0, 0.5, 1.0)]), (0.02, [(0.5, 1.0, 1.0)]))
    path.set_mount(0.03, -0.02, wob)
    _, pitch, roll = path.angles(0.0)
    assert pitch == pytest.approx(0.03 + 0.01 * math.sin(0.5), abs=1e-15)
    assert roll == pytest.approx(-0.02 + 0.02 * math.sin(1.0), abs=1e-15)


def test_shadow_map_closed_form() -> None:
    # a 2 x 2 x 2 m box on the ground plane y = 0 at z = 9..11, the sun 45 degrees up behind the camera:
    # its shadow covers x in [-1, 1], z in [9, 13]
    box = Prim(BOX, 0.0, (0.0, -1.0, 10.0), 0.0, M_HEDGE, np.ones(3), half=(1.0, 1.0, 1.0))
    sun = np.array([0.0, -1.0, -1.0]) / math.sqrt(2.0)
    sm = ShadowMap(Scene([box]), sun, (0.0,), cell=0.05)
    x = np.array([0.0, 0.0, 0.0, 1.5, -0.5, 0.0])
    z = np.array([12.5, 13.5, 8.5, 11.0, 9.6, 30.0])
    v = sm.lookup(x, 0, z, np.full(6, 0.01))
    assert np.allclose(v, [1, 0, 0, 0, 1, 0], atol=0.02), v
    far = sm.lookup(np.array([0.0]), 0, np.array([13.0]), np.array([2.0]))  # a wide footprint: blurred
    assert 0.05 < far[0] < 0.95
    # the same box as a moving vehicle, 1.5 m below a camera at the origin looking along +z: its shadow on the
    # road plane y = 1.5 as the camera sees it (mask 255 inside)
    mover = Prim(BOX, 0.0, (0.0, 0.5, 10.0), 0.0, M_HEDGE, np.ones(3), half=(1.0, 1.0, 1.0), obj=4, moving=True)
    K = np.array([[100.0, 0.0, 100.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
    masks = mover_shadow_masks(Scene([mover]), sun, (1.5,), (np.zeros(3), np.eye(3), K, (200, 100)))
    assert masks is not None and len(masks) == 1
    mask = masks[0].reshape(100, 200)
    for zg, xg, inside in ((12.0, 0.0, True), (10.0, 0.5, True), (16.0, 0.0, False), (11.0, 1.6, False)):
        u, v = round(100 * xg / zg + 100), round(100 * 1.5 / zg + 50)
        assert mask[v, u] == (255 if inside else 0), (zg, xg, mask[v, u])
    far = (np.array([0.0, 0.0, 300.0]), np.eye(3), K, (200, 100))
    assert mover_shadow_masks(Scene([mover]), sun, (1.5,), far) is None  # out of range
    assert mover_shadow_masks(Scene([box]), sun, (1.5,), far) is None  # nothing moves


def test_haze_and_shadowed_light_closed_form() -> None:
    f3 = np.float32
    light = Light("clear", f3([0.3, 0.3, 0.4]), f3([0.6, 0.6, 0.5]), np.zeros(3, f3), 0.1, np.ones(3, f3), 0.0,
                  f3([0.8, 0.8, 0.9]), 500.0, 1.0)  # fmt: skip
    img = np.tile(f3([0.2, 0.4, 0.6]), (3, 1))
    haze(light, img, np.array([0.0, 500.0]), np.array([0, 2]))
    h = 1.0 - math.exp(-1.0)
    assert np.allclose(img[0], [0.2, 0.4, 0.6]) and np.allclose(img[1], [0.2, 0.4, 0.6])
    assert np.allclose(img[2], np.array([0.2, 0.4, 0.6]) * (1 - h) + np.array([0.8, 0.8, 0.9]) * h, atol=1e-6)
    sun = np.array([0.0, -1.0, 0.0])
    col = np.ones((2, 3), f3)
    out = lit(light, sun, col, (0.0, -1.0, 0.0), np.array([0.0, 1.0], f3))
    assert np.allclose(out[0], [0.9, 0.9, 0.9]) and np.allclose(out[1], [0.3, 0.3, 0.4])  # full sun / full shadow


def test_world_spec_switches() -> None:
    assert world_spec("street") == WorldSpec() and world_spec("Mixed") == WorldSpec.v2("mixed")
    s = world_spec("city", no_traffic=True, no_sensor=True)
    assert (s.scene, s.traffic, s.camera, s.distortion, s.sensor, s.light) == ("city", False, True, True, False, True)
    with pytest.raises(DlnetError, match="--scene"):
        world_spec("moon")
    with pytest.raises(DlnetError, match="--textures"):
        world_spec("street", textures=Path("."))


@pytest.mark.parametrize(
    "args, word",
    [
        (["--scene", "moon"], "--scene"),
        (["--textures", "/no/such/folder"], "--textures"),
        (["--height", "1.5"], "--height"),
        (["--scene", "street", "--textures", "."], "--textures"),
    ],
)
def test_cli_bad_values_exit_2_with_one_line(tmp_path: Path, args: list[str], word: str) -> None:
    cmd = [sys.executable, "-m", "dlnet_cli", "synth", str(tmp_path / "x"), "--frames", "2", "--size", "64x32"]
    proc = subprocess.run(cmd + args, capture_output=True, text=True)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and word in lines[0], proc.stderr
    assert not (tmp_path / "x").exists()


def test_cli_default_is_v2_and_height_with_fixed_camera(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["synth", str(tmp_path / "a"), "--frames", "1", "--seed", "2"])  # 832x256
    assert res.exit_code == 0, res.output
    assert _read(tmp_path / "a" / "frames" / "000000.png").shape == (256, 832, 3)
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    assert meta["scene"] == "mixed" and all(meta["spec"][k] for k in ("traffic", "camera", "distortion", "sensor"))
    assert load_intrinsics(tmp_path / "a" / "K.txt").has_distortion
    args = ["synth", str(tmp_path / "b"), "--frames", "2", "--size", "96x32", "--no-camera-randomisation"]
    res = CliRunner().invoke(app, args + ["--height", "1.4", "--no-distortion", "--no-sensor-effects", "--no-light"])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "b" / "meta.json").read_text())
    assert meta["camera_height"] == 1.4 and meta["camera"]["dist"] is None and meta["light"] is None
    assert load_intrinsics(tmp_path / "b" / "K.txt").dist is None
