"""Synth v2 scenery: the scene types (city, residential, highway, rural, mixed), their layouts, clearance along
curves, ground patches, the GT warp check per scene type, photo textures, and the v1 street left unchanged."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.frames import VideoSource
from dlnet_cli.io.images import write_png
from dlnet_cli.synth import SynthDrive
from dlnet_cli.synth.layout import G_ASPHALT, G_GRASS, G_PAVING, Patches
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.photos import PhotoTexture, load_photos
from dlnet_cli.synth.raycast import KBOX, WALK
from dlnet_cli.synth.scene import M_BUILDING, M_CONCRETE, M_FENCE, M_HEDGE, M_RAIL, M_ROOF
from dlnet_cli.synth.scenery import V2_SCENES, Clearance, preset
from dlnet_cli.synth.spec import WorldSpec

SIZE = (208, 64)


def _drive(scene: str, seed: int = 1, frames: int = 8, textures=None, **kw) -> SynthDrive:
    return SynthDrive(seed=seed, frames=frames, size=SIZE, speed=14.0, spec=WorldSpec(scene, textures=textures), **kw)


def _materials(drive: SynthDrive, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB, pixel kind and material per pixel (-1: ground / sky) of frame ``i``."""
    rgb, _, kind, idx, scene = drive._render(i)
    return rgb, kind, np.where(kind >= KBOX, scene.mat[np.maximum(idx, 0)], -1)


def _lateral(drive: SynthDrive, mat: int) -> np.ndarray:
    """Path lateral offsets ``(N, 8)`` (m) of the bounding-box corners of the primitives of material ``mat``."""
    sel = np.flatnonzero(drive.scene.mat == mat)
    c = drive.scene.corners[sel].reshape(-1, 3)
    s0 = np.repeat(drive.scene.s[sel], 8)
    _, d, _ = drive.path.project(c[:, 0], c[:, 2], s0, iters=8)
    return d.reshape(-1, 8)


@pytest.fixture(scope="module")
def video(data_dir: Path) -> Path:
    path = data_dir / "udacity-lanelines" / "solidWhiteRight.mp4"
    if not path.exists():
        pytest.skip(f"{path} not available")
    return path


def test_street_is_v1_bit_for_bit() -> None:
    """WorldSpec() draws nothing new: the v1 street of seed 0 (values recorded from dlnet-synth 1)."""
    assert preset(WorldSpec(), 0, 50.0) is None
    drive = SynthDrive(seed=0, frames=6, size=(96, 48))
    L = drive.layout
    assert (L.lane, L.d_right, L.walk_left) == (3.6726422912138883, 2.5714415326813684, 3.6150127386228488)
    assert L.scene == "street" and L.lane_centers == (0.0, -L.lane) and L.lane_dirs == (1, -1)
    assert len(drive.scene.prims) == 165 and drive.scene.center.sum() == pytest.approx(19084.650951304437, rel=1e-9)
    rgb, depth = drive.render(4)
    assert float(depth.astype(np.float64).sum()) == pytest.approx(71625.81328201294, rel=1e-6)
    assert float(rgb.mean()) == pytest.approx(89.82624421296296, abs=0.05)


def test_preset_mixed_and_turns() -> None:
    picks = {preset(WorldSpec("mixed"), s, 60.0).scene for s in range(30)}
    assert picks == set(V2_SCENES)
    p = preset(WorldSpec("mixed"), 3, 60.0)
    a, b = _drive("mixed", seed=3, frames=4), _drive(p.scene, seed=3, frames=4)
    assert a.layout.scene == p.scene and np.array_equal(a.render(2)[0], b.render(2)[0])  # mixed = the picked scene
    for s in range(30):  # turns within the scene's limit: peak curvature 2 turn / (0.7 L) <= 1 / 20 m
        for scene, length in (("city", 60.0), ("city", 10.0), ("highway", 300.0)):
            turn = preset(WorldSpec(scene), s, length).turn_deg
            assert abs(turn) <= min(math.degrees(0.35 * length / (20.0 if scene == "city" else 250.0)), 90.0) + 1e-9
    p = preset(WorldSpec("city"), 17, 80.0)  # a seed that turns by 45 degrees or more: a cross street at the apex
    assert abs(p.turn_deg) >= 45.0 and any(c0 < 40.0 < c1 for c0, c1 in p.cross)


@pytest.mark.parametrize("scene", V2_SCENES)
def test_static_warp_per_scene_type(scene: str, gt_warp_error) -> None:
    for seed in (0, 1):
        drive = _drive(scene, seed=seed)
        for t in (2, 5):
            rgb_t, depth_t = drive.render(t)
            rgb_s, _ = drive.render(t + 1)
            T = np.linalg.inv(drive.pose(t + 1)) @ drive.pose(t)
            err, valid = gt_warp_error(rgb_t, depth_t, rgb_s, T, drive.K)
            assert err < 0.03 and valid > 0.3, (scene, seed, t, err, valid)


def test_city_buildings_close_tall_with_shop_windows() -> None:
    drive = _drive("city")
    L, sc = drive.layout, drive.scene
    assert L.walk_right <= 3.2 and L.walk_left <= 3.2
    shop = np.flatnonzero((sc.mat == M_BUILDING) & (sc.param[:, 5] == 2.0))
    assert shop.size >= 5
    d = _lateral(drive, M_BUILDING)[np.searchsorted(np.flatnonzero(sc.mat == M_BUILDING), shop)]
    near = np.abs(d).min(1)  # the front face: 0-2 m behind the sidewalk, on its side
    front = np.where(d.mean(1) > 0, L.d_right + L.walk_right, -L.d_left + L.walk_left)
    assert np.all(near - front > -0.05) and np.all(near - front < 2.05)
    _, _, mat = _materials(drive, 3)
    assert (mat == M_BUILDING).mean() > 0.2


def test_residential_houses_roofs_fences_driveways() -> None:
    drive = _drive("residential", seed=2)
    L = drive.layout
    assert L.far_mat == G_GRASS and (L.parking_right or L.parking_left)
    d = _lateral(drive, M_ROOF)
    walls = np.flatnonzero((drive.scene.mat == M_BUILDING) & (drive.scene.param[:, 5] == 3.0))
    assert walls.size >= 5 and d.shape[0] >= 4 * walls.size  # 4 roof tiers per house
    lines = np.where(d.mean(1) > 0, L.d_right + L.walk_right, -L.d_left + L.walk_left)
    assert np.all(np.abs(d).min(1) - lines > 4.0 - 0.5 - 1e-6)  # 4-10 m behind the property line (0.5 m eaves)
    fences = (drive.scene.mat == M_FENCE) | (drive.scene.mat == M_HEDGE)
    assert fences.sum() >= 3
    drives = [r for side in (1.0, -1.0) for r in L.patches.spans(side) if r[4] in (G_PAVING, G_ASPHALT)]
    assert sum(abs(r[1] - r[0] - 3.2) < 1e-9 for r in drives) >= 3  # 3.2 m driveways
    assert max((_materials(drive, t)[2] == M_ROOF).sum() for t in (0, 4)) > 20


def test_highway_lanes_rails_barriers() -> None:
    drive = _drive("highway", seed=0)
    L = drive.layout
    n = len(L.lane_centers)
    assert n in (4, 6) and sum(L.lane_dirs) == 0 and 0.0 in L.lane_centers
    same = sorted(c for c, v in zip(L.lane_centers, L.lane_dirs, strict=True) if v > 0)
    assert np.allclose(np.diff(same), L.lane) and len(L.lane_lines) == n - 2
    assert all(np.isclose(min(abs(c - x) for x in L.lane_centers), L.lane / 2) for c in L.lane_lines)
    assert L.d_right - max(same) - L.lane / 2 >= 2.5  # a wide shoulder
    assert (drive.scene.mat == M_RAIL).sum() > 10
    assert L.median is not None or (drive.scene.mat == M_CONCRETE).sum() > 10
    assert max((_materials(drive, t)[2] == M_RAIL).sum() for t in (0, 4)) > 20


def test_rural_grass_ground() -> None:
    drive = _drive("rural")
    assert drive.layout.walk_mat == G_GRASS and len(drive.layout.lane_centers) == 2
    rgb, kind, _ = _materials(drive, 3)
    walk = rgb[kind == WALK].astype(float)
    assert walk.shape[0] > 500
    g = walk[:, 1] - 0.5 * (walk[:, 0] + walk[:, 2])
    assert g.mean() > 10  # green
    city_rgb, city_kind, _ = _materials(_drive("city"), 3)
    paving = city_rgb[city_kind == WALK].astype(float)
    assert (paving[:, 1] - 0.5 * (paving[:, 0] + paving[:, 2])).mean() < 3  # grey


def test_scene_types_differ() -> None:
    imgs = {s: _drive(s, seed=4, frames=4).render(2)[0].astype(float) for s in V2_SCENES + ("street",)}
    keys = list(imgs)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            assert np.abs(imgs[a] - imgs[b]).mean() > 8, (a, b)


def test_nothing_in_the_road_through_a_turn(gt_warp_error) -> None:
    drive = SynthDrive(seed=17, frames=81, size=(96, 32), spec=WorldSpec("city"))
    assert abs(drive.preset.turn_deg) >= 45.0
    L = drive.layout
    for mat in (M_BUILDING, M_FENCE, M_HEDGE):
        d = _lateral(drive, mat)
        assert np.all((d.min(1) > L.d_right - 1e-3) | (d.max(1) < L.d_left + 1e-3)), mat
    _, heading = drive.path.interp(np.array([0.0, 80.0]))[1:]
    assert abs(math.degrees(heading[1] - heading[0]) - drive.preset.turn_deg) < 15.0
    rgb_t, depth_t = drive.render(40)
    err, _ = gt_warp_error(rgb_t, depth_t, drive.render(41)[0], np.linalg.inv(drive.pose(41)) @ drive.pose(40), drive.K)
    assert err < 0.03


def test_clearance_on_a_90_degree_turn() -> None:
    path = RoadPath(np.random.default_rng(0), 60.0, turn_deg=90.0)  # peak curvature 2 (pi / 2) / 42 m: R = 13.4 m
    c = Clearance(path, 60.0, [(5.0, 12.0)])
    assert not c(29.0, 31.0, 10.0)  # inside the curve beyond R / 2: its offset folds
    assert c(29.0, 31.0, -30.0)  # outside: fine
    assert c(29.0, 31.0, 5.0) and not c(20.0, 40.0, 5.0)  # a 20 m box would bulge 3.7 m into the road
    assert not c(10.0, 11.0, -20.0)  # across the cross street
    assert c.seg(29.0, 31.0) == pytest.approx(math.sqrt(0.4 / (math.pi / 42.0)), rel=0.08)


def test_patches_clip_and_filter() -> None:
    p = Patches()
    p.add(1.0, 0.0, 10.0, 0.0, math.inf, G_GRASS)
    p.add(1.0, 5.0, 20.0, 0.0, 5.0, G_ASPHALT)  # keeps only [10, 20)
    assert p.spans(1.0)[:, :2].tolist() == [[0.0, 10.0], [10.0, 20.0]] and p.spans(-1.0).shape == (0, 6)
    s, dd = np.array([2.0, 12.0, 12.0, 19.75, 25.0]), np.array([1.0, 1.0, 6.0, 1.0, 1.0])
    fs = np.array([1e-3, 1e-3, 1e-3, 1.0, 1e-3])
    cover, mat, _ = p.lookup(1.0, s, dd, fs, np.full(5, 1e-3))
    assert np.allclose(cover, [1.0, 1.0, 0.0, 0.75, 0.0]) and mat.tolist() == [G_GRASS] + [G_ASPHALT] * 4


def test_photo_textures_from_a_video(video: Path, gt_warp_error) -> None:
    tex = load_photos(video, 3)
    assert isinstance(tex, PhotoTexture)
    detail, tint = tex.levels[0], tex.tint_tex.levels[0]
    assert detail.shape == (512, 512, 3) and np.allclose(detail.mean((0, 1)), 0.5, atol=0.01)
    assert np.all((detail.std((0, 1)) > 0.16) & (detail.std((0, 1)) < 0.181))  # 0.18 before clipping to [0, 1]
    assert np.allclose(tint.mean((0, 1)), 1.0, atol=0.02) and tint.min() >= 0.7 and tint.max() <= 1.3
    u = np.linspace(0.0, 50.0, 500)
    wide = tex.sample(u, u, np.full(u.size, 1e3), 0.03)  # the top of the mip pyramid: the mean, no aliasing
    assert np.allclose(wide, 0.5, atol=0.02)
    assert not np.array_equal(load_photos(video, 4).levels[0], detail)  # crops differ per seed
    plain, photo = _drive("city"), _drive("city", textures=video)
    rgb0, depth0 = plain.render(3)
    rgb1, depth1 = photo.render(3)
    assert np.array_equal(depth0, depth1) and np.abs(rgb0.astype(float) - rgb1).mean() > 2.0
    assert np.array_equal(_drive("city", textures=video).render(3)[0], rgb1)  # deterministic
    err, _ = gt_warp_error(rgb1, depth1, photo.render(4)[0], np.linalg.inv(photo.pose(4)) @ photo.pose(3), photo.K)
    assert err < 0.03


def test_photo_textures_from_folders(video: Path, tmp_path: Path) -> None:
    images = tmp_path / "images"
    images.mkdir()
    for f in VideoSource(video, every=50, max_frames=3):
        write_png(images / f"{f.name}.png", f.rgb)
    (images / "notes.txt").write_text("not an image")
    videos = tmp_path / "videos"
    videos.mkdir()
    shutil.copy(video, videos / "clip.mp4")
    plain = _drive("rural", frames=4).render(2)
    for source in (images, videos, images / "000050.png"):
        rgb, depth = _drive("rural", frames=4, textures=source).render(2)
        assert np.array_equal(depth, plain[1]) and np.abs(rgb.astype(float) - plain[0]).mean() > 1.0, source


def test_photo_textures_errors(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no pictures here")
    (tmp_path / "fake.mp4").write_bytes(b"not a video at all")
    cases = ((tmp_path / "empty", "holds no image"), (tmp_path / "fake.mp4", "not an image folder"))
    for path, msg in cases + ((tmp_path / "missing", "does not exist"),):
        with pytest.raises(DlnetError, match=msg) as info:
            SynthDrive(seed=1, frames=2, size=(32, 16), spec=WorldSpec("city", textures=path))
        assert "\n" not in str(info.value)
