"""Traffic (synth/traffic.py, vehicles.py): exact masks / depth of a hand-placed vehicle, ids, the lead vehicle,
the static GT warp with traffic, determinism, and the v1 street untouched."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dlnet_cli.geometry.warp import warp
from dlnet_cli.synth import SynthDrive
from dlnet_cli.synth.spec import WorldSpec
from dlnet_cli.synth.traffic import LEAD_GAP, Traffic, Vehicle, lanes, plan_traffic
from dlnet_cli.synth.vehicles import CLASSES, box_model, make

TRAFFIC = WorldSpec(traffic=True)


def _rear_face_hits(drive: SynthDrive, i: int, s: float, length: float, width: float, tall: float):
    """Closed form for a box vehicle centered on the path at arc length ``s`` (its ends on the path, its middle half
    a sagitta inside the curve): the pixels whose rays hit its rear face (a plane), their depth, and the smallest
    distance (m) of a hit to the face's edges (|.|, any pixel)."""
    W, H = drive.size
    front, rear, mid = (np.array(drive.path.place(q, 0.0)[:2]) for q in (s + 0.5 * length, s - 0.5 * length, s))
    x, z = 0.5 * (0.5 * (front + rear) + mid)
    e = np.array([front[0] - rear[0], 0.0, front[1] - rear[1]]) / np.linalg.norm(front - rear)  # along the vehicle
    lat = np.array([e[2], 0.0, -e[0]])
    p0 = np.array([x, drive.height - 0.5 * tall, z]) - 0.5 * length * e  # rear face center
    T = drive.pose(i)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(drive.K).T @ T[:3, :3].T  # camera z = 1
    o = T[:3, 3]
    t = ((p0 - o) @ e) / (rays @ e)
    q = o + t[..., None] * rays - p0
    edge = np.minimum(0.5 * width - np.abs(q @ lat), 0.5 * tall - np.abs(q[..., 1]))
    return (edge > 0) & (t > 0), t, np.abs(edge).min()


@pytest.mark.parametrize("moving", [True, False])
def test_hand_placed_box_vehicle_mask_ids_depth_exact(moving: bool) -> None:
    drive = SynthDrive(seed=2, frames=6, size=(208, 64), spec=TRAFFIC)
    length, width, tall, gap = 4.0, 1.8, 2.4, 9.3  # taller than the camera: only the rear face is seen
    v = drive.speed if moving else 0.0
    veh = Vehicle(7, box_model(length, width, tall), gap + 0.5 * length, 0.0, v)
    drive.traffic = Traffic(drive.scene, [veh], drive.path, drive.height)
    for i in (0, 4):
        f = drive.render_frame(i)
        s = veh.s0 + v * i / drive.fps
        hit, t, margin = _rear_face_hits(drive, i, s, length, width, tall)
        assert margin > 1e-4 and hit.sum() > 500  # no pixel center on an edge; the box is big on screen
        assert np.array_equal(f.ids, np.where(hit, 7, 0).astype(np.int32))
        assert np.array_equal(f.moving, hit if moving else np.zeros_like(hit))
        assert np.allclose(f.depth[hit], t[hit], rtol=2e-6, atol=0)
        assert f.ids.dtype == np.int32 and not (f.sky & hit).any()
        if moving:  # the box keeps pace with the camera: the same gap in every frame
            assert abs(float(np.median(t[hit])) - gap) < 0.05


def test_plan_ids_unique_and_parts_carry_them() -> None:
    drive = SynthDrive(seed=5, frames=40, size=(208, 64), spec=TRAFFIC)
    vehicles = drive.traffic.vehicles
    assert [v.vid for v in vehicles] == list(range(1, len(vehicles) + 1))
    assert {v.model.cls for v in vehicles} <= set(CLASSES) and any(v.moving for v in vehicles)
    counts = np.bincount(drive.traffic.base.obj, minlength=len(vehicles) + 1)
    assert counts[1:].tolist() == [len(v.model.mat) for v in vehicles]
    assert counts[0] == len(drive.traffic.base.obj) - sum(len(v.model.mat) for v in vehicles)
    movers = [v.vid for v in vehicles if v.moving]
    seen = set()
    for i in (0, 20, 39):
        f = drive.render_frame(i)
        seen |= set(np.unique(f.ids).tolist())
        assert np.array_equal(f.moving, np.isin(f.ids, movers))  # the mask is exactly the moving vehicles' pixels
        assert (f.depth[f.ids > 0] > 0).all()
    assert len(seen) >= 5 and seen <= set(range(len(vehicles) + 1))


def test_lead_vehicle_in_ego_lane_in_most_drives() -> None:
    frames, fps, speed = 100, 10.0, 10.0
    ok = 0
    for seed in range(25):
        drive = SynthDrive(seed=seed, frames=frames, fps=fps, speed=speed, size=(64, 32), spec=TRAFFIC)
        gaps = np.array([drive.traffic.lead_gap(i / fps, i * speed / fps) for i in range(frames)])
        assert gaps.min() >= 3.0, seed  # never closer than 3 m: the camera path is never intersected
        ok += bool(((gaps >= 3.0) & (gaps <= 40.0)).all())
    assert ok >= 19, ok  # LEAD_P = 0.88 of the drives: a lead vehicle 3-40 m ahead over the whole drive
    assert LEAD_GAP[0] >= 3.0 and LEAD_GAP[1] <= 40.0


def test_lead_vehicle_seen_straight_ahead() -> None:
    drive = SynthDrive(seed=1, frames=30, size=(208, 64), spec=TRAFFIC)
    W, H = drive.size
    f, cy = drive.K[0, 0], drive.K[1, 2]
    for i in (0, 15, 29):
        gap = drive.traffic.lead_gap(i / drive.fps, i * drive.speed / drive.fps)
        assert 3.0 <= gap <= 40.0
        lead = min(
            (v for v in drive.traffic.vehicles if abs(v.d) < 0.5 and v.s0 + v.v * i / drive.fps > 0),
            key=lambda v: v.s0 + v.v * i / drive.fps,
        )
        fr = drive.render_frame(i)
        row = int(round(cy + f * (drive.height - 0.65) / gap))  # 0.65 m above the road, on its rear
        assert fr.ids[row, W // 2] == lead.vid
        assert abs(float(fr.depth[row, W // 2]) - gap) < 0.5


def _masked_warp_error(drive: SynthDrive, t: int) -> tuple[float, float]:
    """GT warp of frame t+1 onto frame t over static pixels: pixels of moving vehicles in frame t, and those
    that land on moving vehicles in frame t+1, are left out."""
    ft, fs = drive.render_frame(t), drive.render_frame(t + 1)
    src = np.concatenate([fs.clean / 255.0, fs.moving[..., None]], -1)
    src = torch.from_numpy(src).permute(2, 0, 1)[None].double()
    dep = torch.from_numpy(np.where(ft.moving, 0.0, ft.depth).astype(np.float64))[None, None]
    T = torch.from_numpy(np.linalg.inv(drive.pose(t + 1)) @ drive.pose(t))[None]
    warped, valid = warp(src, dep, T, torch.from_numpy(drive.K)[None])
    m = (valid[0, 0] > 0) & (warped[0, 3] == 0)
    err = (warped[0, :3] - torch.from_numpy(ft.clean / 255.0).permute(2, 0, 1)).abs().mean(0)
    return float(err[m].mean()), float(m.double().mean())


@pytest.mark.parametrize("seed", [0, 11])
def test_gt_warp_on_static_pixels_with_traffic(seed: int) -> None:
    drive = SynthDrive(seed=seed, frames=8, size=(208, 64), speed=14.0, fps=10.0, spec=TRAFFIC)
    moving_seen = 0
    for t in (2, 6):
        err, frac = _masked_warp_error(drive, t)
        assert err < 0.03 and frac > 0.3, (seed, t, err, frac)
        moving_seen += int(drive.render_frame(t).moving.sum())
    assert moving_seen > 0


def test_traffic_determinism_and_v1_untouched() -> None:
    a = SynthDrive(seed=9, frames=12, size=(96, 32), spec=TRAFFIC).render_frame(7)
    b = SynthDrive(seed=9, frames=12, size=(96, 32), spec=TRAFFIC).render_frame(7)
    for k in ("rgb", "clean", "depth", "sky", "moving", "ids"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (a.ids > 0).any()
    v1 = SynthDrive(seed=9, frames=12, size=(96, 32))
    assert v1.traffic is None and v1.scene.obj.max(initial=0) == 0
    f = v1.render_frame(7)
    rgb, depth = v1.render(7)
    assert not f.ids.any() and not f.moving.any() and np.array_equal(f.clean, rgb) and np.array_equal(f.depth, depth)
    p1 = plan_traffic(9, v1.layout, 12, 10.0, 10.0)
    p2 = plan_traffic(9, v1.layout, 12, 10.0, 10.0)
    assert [(v.s0, v.d, v.v, v.model.cls) for v in p1] == [(v.s0, v.d, v.v, v.model.cls) for v in p2]


def test_models_have_realistic_sizes_and_every_part() -> None:
    rng = np.random.default_rng(0)
    sizes = {"car": (4.5, 1.8, 1.5), "van": (5.0, 2.0, 2.2), "truck": (14.5, 2.5, 3.6), "bus": (12.0, 2.5, 3.2)}
    for cls in CLASSES:
        m = make(cls, rng)
        L, W, H = sizes[cls]
        assert abs(m.length - L) < 0.12 * L + 0.8 and abs(m.width - W) < 0.15 and abs(m.height - H) < 0.35, cls
        g = m.geom  # parts inside the footprint (lamps, bumpers, plates at most 8 cm proud)
        assert (np.abs(g[:, 1]) + g[:, 5] <= 0.5 * m.length + 0.081).all(), cls
        assert (np.abs(g[:, 0]) + g[:, 4] <= 0.5 * m.width + 0.021).all() and (g[:, 3] <= m.height + 1e-9).all()
        assert set(np.unique(m.mat).tolist()) == set(range(7, 12)), cls  # M_BODY .. M_BUMPER


def test_lanes_of_the_v1_layouts() -> None:
    for seed in (0, 3, 8):
        L = SynthDrive(seed=seed, frames=2, size=(64, 32)).layout
        got = lanes(L)
        assert (0.0, 1.0) in got and (-L.lane, -1.0) in got and len(got) == 2  # ego lane + the oncoming lane


def test_face_detail_culling_changes_no_pixel(monkeypatch) -> None:
    drive = SynthDrive(seed=8, frames=20, size=(208, 64), spec=TRAFFIC)
    tr = drive.traffic
    frames = [drive.render_frame(i) for i in (0, 10, 19)]
    assert tr._faces.size > 0  # lamps, bumpers and plates of the faces the camera is behind are culled
    culled = np.isnan(tr.scene_at(1.0, 10.0, drive.pose(10)[:3, 3]).corners[tr._faces, 0, 0]).mean()
    assert 0.3 < culled < 0.9
    original = Traffic.scene_at
    monkeypatch.setattr(Traffic, "scene_at", lambda self, t, s, o=None: original(self, t, s, None))
    for f, i in zip(frames, (0, 10, 19), strict=True):
        g = drive.render_frame(i)
        assert np.array_equal(f.clean, g.clean) and np.array_equal(f.depth, g.depth) and np.array_equal(f.ids, g.ids)
