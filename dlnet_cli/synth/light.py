"""Randomised light of a v2 drive (``WorldSpec.light``): sun, sky, clouds, haze and cast shadows on the ground.

:func:`draw_light` (the LIGHT generator, ``np.random.default_rng([seed, LIGHT_TAG])``) picks a mode:

* ``clear``: high sun, blue gradient sky with a sun glow and a few clouds, crisp shadows;
* ``cloudy``: clouds over half the sky, softer light;
* ``overcast``: grey sky and clouds, strong ambient light, weak sun and faint shadows (low contrast);
* ``dusk``: low warm sun, orange horizon and dark zenith, dim light, long shadows;

each with a chance of haze: a blend toward the horizon colour by ``1 - exp(-range / haze_m)`` (range in meters,
``haze_m`` 400-2000 m: mild). Clouds are noise at infinity, a function of the ray direction only (a virtual cloud
plane), filtered by the pixel footprint. :class:`ShadowMap` holds where the sun is blocked on the ground planes:
a world-anchored top-down raster of the scene's primitives projected along the sun, made once per drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dlnet_cli.synth.scene import BOX, CYL, SPH, Scene

LIGHT_TAG = 0x119E  # the light's random generator: np.random.default_rng([seed, LIGHT_TAG])
MODES = ("clear", "cloudy", "overcast", "dusk")
_MODE_P = (0.4, 0.25, 0.2, 0.15)


@dataclass
class Light:
    """Light and sky of a drive beyond the v1 look (RGB float32; the sun direction stays in ``Look.sun``).

    Attributes:
        mode: one of :data:`MODES`.
        amb_rgb, sun_rgb: ``(3,)`` ambient light and direct sun light (multiplies the Lambert cosine).
        glow_rgb, glow_w: sun halo colour in the sky and its angular width (rad).
        cloud_rgb, cover: cloud colour and the cloud cover (0: none .. 1: full).
        haze_rgb, haze_m: haze colour and distance scale (m; ``inf``: no haze).
        shadow_k: share of the sun light blocked in shadow.
        pix: angular size of a pixel (rad, ``1 / fx``), set by the drive (cloud filtering).
        shadow: the drive's :class:`ShadowMap` (``None``: no cast shadows).
        dome: the drive's :class:`SkyDome` (``None``: :func:`sky_direct` per pixel).
    """

    mode: str
    amb_rgb: np.ndarray
    sun_rgb: np.ndarray
    glow_rgb: np.ndarray
    glow_w: float
    cloud_rgb: np.ndarray
    cover: float
    haze_rgb: np.ndarray
    haze_m: float
    shadow_k: float
    pix: float = 1.0 / 500.0
    shadow: ShadowMap | None = None
    dome: SkyDome | None = None


def _sun_dir(az: float, el: float) -> np.ndarray:
    """Unit world direction towards the sun (y down) at azimuth ``az`` (rad from +z towards +x), elevation ``el``."""
    return np.array([math.cos(el) * math.sin(az), -math.sin(el), math.cos(el) * math.cos(az)])


def draw_light(rng: np.random.Generator, look) -> Light:
    """Draw a light mode and its parameters; sets ``look.sun``, ``look.ambient``, ``look.sky_h`` / ``sky_z``."""
    mode = MODES[int(rng.choice(len(MODES), p=_MODE_P))]
    c32 = np.float32
    az = rng.uniform(0, 2 * np.pi)
    if mode == "dusk":
        el, amb, dim = rng.uniform(0.03, 0.2), rng.uniform(0.3, 0.45), rng.uniform(0.45, 0.7)
        sun_col = np.array([1.0, rng.uniform(0.5, 0.65), rng.uniform(0.25, 0.4)]) * 1.6
        amb_col = np.array([0.62, 0.62, 0.85])
        sky_h = np.array([0.95, rng.uniform(0.5, 0.65), rng.uniform(0.3, 0.45)]) * rng.uniform(0.7, 0.9)
        sky_z = np.array([0.14, 0.18, 0.38]) * rng.uniform(0.8, 1.2)
        glow, glow_w, cover, shadow_k = sun_col * 0.25, 0.25, rng.uniform(0.0, 0.4), 0.9
    elif mode == "overcast":
        el, amb, dim = rng.uniform(0.4, 1.2), rng.uniform(0.8, 0.92), rng.uniform(0.85, 1.05)
        sun_col, amb_col = np.array([1.0, 1.0, 1.0]), np.array([0.97, 0.99, 1.03])
        g = rng.uniform(0.62, 0.82)
        sky_h, sky_z = np.array([g, g, g * 1.02]), np.array([g, g, g * 1.04]) * rng.uniform(0.8, 0.95)
        glow, glow_w, cover, shadow_k = np.zeros(3), 0.3, 1.0, 0.35
    else:
        cloudy = mode == "cloudy"
        el = rng.uniform(0.35, 1.2)
        amb = rng.uniform(0.45, 0.6) if cloudy else rng.uniform(0.32, 0.5)
        dim = rng.uniform(0.9, 1.05)
        sun_col = np.array([1.0, rng.uniform(0.94, 1.0), rng.uniform(0.84, 0.95)]) * 1.1
        amb_col = np.array([0.88, 0.94, 1.08])
        sky_h = np.array([0.78, 0.84, 0.92]) * rng.uniform(0.85, 1.05)
        sky_z = np.array([rng.uniform(0.2, 0.4), rng.uniform(0.4, 0.58), 0.86]) * rng.uniform(0.8, 1.1)
        glow, glow_w = np.array([1.0, 0.95, 0.8]) * 0.35, 0.12
        cover, shadow_k = (rng.uniform(0.35, 0.7), 0.8) if cloudy else (rng.uniform(0.0, 0.3), 0.92)
    look.sun, look.ambient = _sun_dir(az, el), float(amb)
    look.sky_h, look.sky_z = sky_h.astype(c32), sky_z.astype(c32)
    p_haze = {"clear": 0.25, "cloudy": 0.35, "overcast": 0.6, "dusk": 0.4}[mode]
    haze_m = rng.uniform(400.0, 2000.0) if rng.random() < p_haze else math.inf
    cloud = sky_h * (1.15 if mode != "dusk" else 0.9) if mode != "overcast" else sky_h * 1.05
    return Light(
        mode=mode,
        amb_rgb=(amb * dim * amb_col).astype(c32),
        sun_rgb=((1.0 - amb) * dim * sun_col).astype(c32),
        glow_rgb=glow.astype(c32),
        glow_w=float(glow_w),
        cloud_rgb=np.clip(cloud, 0, 1).astype(c32),
        cover=float(cover),
        haze_rgb=sky_h.astype(c32),
        haze_m=float(haze_m),
        shadow_k=float(shadow_k),
    )


def sky_color(look, light: Light, ds: np.ndarray) -> np.ndarray:
    """Sky ``(N, 3)`` float32 for world ray directions ``ds`` ``(N, 3)`` (a function of the direction only): from
    the drive's :class:`SkyDome` when it has one, else :func:`sky_direct`."""
    if light.dome is not None:
        return light.dome.lookup(ds)
    u = (ds / np.sqrt(np.einsum("ij,ij->i", ds, ds))[:, None]).astype(np.float32)
    return sky_direct(look, light, u)


def sky_direct(look, light: Light, u: np.ndarray) -> np.ndarray:
    """Sky ``(N, 3)`` float32 for unit world directions ``u`` ``(N, 3)``: elevation gradient, sun glow, clouds on a
    virtual plane at infinity (noise of ``look.tex`` at ``(x, z) / elevation``, box-filtered by the pixel's
    footprint there, so clouds fade to their mean toward the horizon)."""
    elev = np.clip(-u[:, 1] * 2.5, 0.0, 1.0)[:, None]
    col = look.sky_h * (1.0 - elev) + look.sky_z * elev
    sun = look.sun.astype(np.float32)
    if light.glow_rgb.any():
        cosang = u @ sun
        col = col + light.glow_rgb * np.exp((cosang - 1.0) * (1.0 / (light.glow_w * light.glow_w)))[:, None]
    if light.cover > 0.0:
        up = np.maximum(-u[:, 1], 0.03)
        scale = 6.0  # cloud-plane units per ray slope: about 6 cloud cells across the zenith
        cu, cv = u[:, 0] / up * scale + 500.0, u[:, 2] / up * scale + 300.0
        nz = look.tex.sample(cu, cv, scale * light.pix / (up * up), 1.0)
        if light.cover < 1.0:
            thr = 0.62 - 0.3 * light.cover  # noise ~ 0.5 +- 0.18
            c, shade = np.clip((nz[:, 0] - thr) * (1.0 / 0.1), 0.0, 1.0), 0.8 + 0.45 * nz[:, 1:2]
        else:
            c, shade = np.full(len(u), 0.8, np.float32), 0.8 + 0.4 * nz[:, 1:2]
        col = col * (1.0 - c[:, None]) + light.cloud_rgb * shade * c[:, None]
    return col.astype(np.float32)


class SkyDome:
    """The sky of a drive tabulated once over the upper hemisphere (:func:`sky_direct` at the texel directions),
    in the azimuthal equidistant projection: texel ``(x, z) / |(x, z)| * zenith angle / (pi / 2)`` of the unit
    direction, so one texel is the same angle everywhere (``pi / n`` rad, about a pixel); rays below the horizon
    take the horizon's colour. A lookup is one bilinear ``cv2.remap`` per frame instead of the noise per pixel."""

    def __init__(self, look, light: Light) -> None:
        n = int(min(max(math.ceil(math.pi / light.pix), 128), 1024))
        g = np.linspace(-1.0, 1.0, n)
        cz, cx = np.meshgrid(g, g, indexing="ij")
        r = np.sqrt(cx * cx + cz * cz)
        th = np.minimum(r, 1.0) * (0.5 * math.pi)  # zenith angle
        with np.errstate(invalid="ignore", divide="ignore"):
            hx, hz = np.where(r > 0, cx / r, 0.0), np.where(r > 0, cz / r, 0.0)
        u = np.stack([np.sin(th) * hx, -np.cos(th), np.sin(th) * hz], -1).reshape(-1, 3).astype(np.float32)
        self.n = n
        self.table = sky_direct(look, light, u).reshape(n, n, 3)

    def lookup(self, ds: np.ndarray) -> np.ndarray:
        """Sky ``(N, 3)`` float32 of world ray directions ``ds`` ``(N, 3)`` (any length)."""
        d = ds.astype(np.float32)
        h = np.sqrt(d[:, 0] * d[:, 0] + d[:, 2] * d[:, 2])
        th = np.arctan2(h, -d[:, 1])  # zenith angle in [0, pi]
        k = np.minimum(th * np.float32(2.0 / math.pi), 1.0) / np.maximum(h, np.float32(1e-12))
        s = np.float32(0.5 * (self.n - 1))
        mx, mz = (d[:, 0] * k + 1.0) * s, (d[:, 2] * k + 1.0) * s
        return _remap_points(self.table, mx, mz, cv2.BORDER_REPLICATE)


def lit(light: Light, sun: np.ndarray, col: np.ndarray, n: tuple, shadow: np.ndarray | None) -> np.ndarray:
    """Colored ambient + Lambert sun light of colors ``col`` ``(N, 3)`` with unit normals ``n`` (tuple of arrays /
    scalars); ``shadow`` ``(N,)`` in [0, 1] (1: sun blocked) or ``None``."""
    s = tuple(sun.tolist())
    lam = np.maximum(n[0] * s[0] + n[1] * s[1] + n[2] * s[2], 0.0)
    if shadow is not None:
        lam = lam * (1.0 - light.shadow_k * shadow)
    lam = np.asarray(lam, np.float32)
    light_rgb = light.amb_rgb + light.sun_rgb * (lam[:, None] if lam.ndim else lam)
    return col * light_rgb


def haze(light: Light, img: np.ndarray, rng_m: np.ndarray, sel: np.ndarray) -> None:
    """Blend pixels ``sel`` of ``img`` ``(P, 3)`` toward the haze colour by ``1 - exp(-range / haze_m)``, in place;
    ``rng_m``: ``(len(sel),)`` distance from the camera (m)."""
    if not math.isfinite(light.haze_m) or sel.size == 0:
        return
    h = (1.0 - np.exp(rng_m.astype(np.float32) * np.float32(-1.0 / light.haze_m)))[:, None]
    img[sel] = img[sel] * (1.0 - h) + light.haze_rgb * h


class ShadowMap:
    """Where the sun is blocked on horizontal ground planes ``y = planes[k]`` (m, y down): for each plane a
    top-down raster (``cell`` m, world x -> columns, z -> rows) of the convex shadows of the primitives (boxes and
    cylinders: hull of the points projected along the sun; spheres: ellipses), antialiased and slightly blurred
    (penumbra), with a 4-level pyramid for footprint-filtered (trilinear) lookups, all in one atlas. World-anchored:
    made once, of the static primitives (``static``: their rows in ``scene``; default all); the moving vehicles'
    shadows are drawn per frame by :func:`mover_shadow_masks`."""

    LEVELS = 4

    def __init__(
        self,
        scene: Scene,
        sun: np.ndarray,
        planes: tuple[float, ...],
        cell: float = 0.1,
        static: np.ndarray | None = None,
    ) -> None:
        self.planes = tuple(float(p) for p in planes)
        self.sun = np.asarray(sun, np.float64)
        self._rows = np.arange(len(scene.prims)) if static is None else np.asarray(static)
        pts = scene.corners[self._rows].reshape(-1, 3) if self._rows.size else np.zeros((1, 3))
        pts = pts[np.isfinite(pts).all(1)] if np.isfinite(pts).all(1).any() else np.zeros((1, 3))
        lo, hi = pts[:, [0, 2]].min(0) - 20.0, pts[:, [0, 2]].max(0) + 20.0
        cell = max(cell, math.sqrt(float(np.prod(hi - lo)) / 6e6))  # at most ~6M cells per plane
        self.cell, self.origin = cell, lo
        nx, nz = (int(math.ceil(v / cell)) + 1 for v in hi - lo)
        pyrs = []
        for y in self.planes:
            img = np.zeros((nz, nx), np.uint8)
            self._fill(scene, img, y)
            pyr = [cv2.GaussianBlur(img, (0, 0), 0.8)]
            for _ in range(self.LEVELS - 1):
                pyr.append(cv2.pyrDown(pyr[-1]))
            pyrs.append(pyr)
        # atlas: level l of every plane stacked vertically (2 empty rows between), the levels side by side
        self.row_step = np.array([pyrs[0][lv].shape[0] + 2 for lv in range(self.LEVELS)], np.float32)
        widths = [pyrs[0][lv].shape[1] + 2 for lv in range(self.LEVELS)]
        self.col_off = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.float32)
        self.atlas = np.zeros((int(self.row_step[0]) * len(pyrs), int(sum(widths))), np.uint8)
        for lv in range(self.LEVELS):
            for k, pyr in enumerate(pyrs):
                r0, c0 = k * int(self.row_step[lv]), int(self.col_off[lv])
                self.atlas[r0 : r0 + pyr[lv].shape[0], c0 : c0 + pyr[lv].shape[1]] = pyr[lv]
        self.scale = (0.5 ** np.arange(self.LEVELS)).astype(np.float32)  # pyrDown: level-l texel j = 2^l j

    def _grid(self, p: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` -> fixed-point raster coordinates (4 fractional bits) ``(..., 2)`` int32."""
        g = (p[..., [0, 2]] - self.origin) * (16.0 / self.cell)
        return np.round(g).astype(np.int32)

    def _fill(self, scene: Scene, img: np.ndarray, y: float) -> None:
        """Rasterise the shadows of the primitives onto the plane ``y`` into ``img`` (255 = shadow)."""
        ring = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        ang = math.degrees(math.atan2(self.sun[2], self.sun[0]))  # the sun's azimuth on the raster (x, z)
        stretch = 1.0 / max(-self.sun[1], 0.02)  # a sphere's shadow: r across the sun, r / sin(elevation) along
        for k in self._rows.tolist():
            p = scene.prims[k]
            if p.type == SPH:
                c = self._grid(on_plane(np.asarray(p.c, np.float64), y, self.sun))
                a = 16.0 * p.r / self.cell
                axes = (int(round(a * stretch)), int(round(a)))
                cv2.ellipse(img, (int(c[0]), int(c[1])), axes, ang, 0, 360, 255, -1, cv2.LINE_AA, 4)
                continue
            if p.type == CYL:
                xs, zs = p.c[0] + p.r * np.cos(ring), p.c[2] + p.r * np.sin(ring)
                q = np.concatenate([np.stack([xs, np.full(12, y0), zs], -1) for y0 in p.y])
            elif p.type == BOX:
                q = scene.corners[k]
            else:
                continue
            if np.isfinite(q).all():
                cv2.fillConvexPoly(img, cv2.convexHull(self._grid(on_plane(q, y, self.sun))), 255, cv2.LINE_AA, 4)

    def lookup(self, x: np.ndarray, plane: int | np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Shadow ``(N,)`` float32 in [0, 1] at ground points ``(x, z)`` (m) on ``planes[plane]`` (an index, or one
        per point), box-filtered over the pixel footprint ``fp`` (m): trilinear between the two pyramid levels
        around ``log2(fp / cell)``."""
        n = x.size
        if n == 0:
            return np.zeros(0, np.float32)
        f32 = np.float32
        inv = f32(1.0 / self.cell)
        gx = (np.asarray(x, f32) - f32(self.origin[0])) * inv
        gz = (np.asarray(z, f32) - f32(self.origin[1])) * inv
        k = np.asarray(plane, f32)
        lod = np.minimum(np.log2(np.maximum(np.asarray(fp, f32) * inv, f32(1.0))), f32(self.LEVELS - 1.001))
        l0 = lod.astype(np.int64)
        w1 = lod - l0
        l1 = np.minimum(l0 + 1, self.LEVELS - 1)
        mx = np.concatenate([gx * self.scale[l0] + self.col_off[l0], gx * self.scale[l1] + self.col_off[l1]])
        mz = np.concatenate([gz * self.scale[l0] + k * self.row_step[l0], gz * self.scale[l1] + k * self.row_step[l1]])
        v = _sample(self.atlas, mx, mz)
        return v[:n] * (f32(1.0) - w1) + v[n:] * w1


def on_plane(p: np.ndarray, y: float, sun: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` moved away from the ``sun`` (unit, y < 0) onto the plane ``y``: their shadows (points
    below the plane stay where they are)."""
    lam = np.maximum((p[..., 1] - y) / sun[1], 0.0)
    return p - lam[..., None] * sun


def _clip_near(cam: np.ndarray, near: float) -> np.ndarray:
    """The convex polygon ``cam`` ``(n, 3)`` (camera frame, in order) clipped to ``z >= near`` (Sutherland-Hodgman)."""
    if (cam[:, 2] >= near).all():
        return cam
    pts, out = cam.tolist(), []
    for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            w = (near - a[2]) / (b[2] - a[2])
            out.append([a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w, near])
    return np.array(out).reshape(-1, 3)


def mover_shadow_masks(
    scene: Scene, sun: np.ndarray, planes: tuple[float, ...], cam: tuple, radius: float = 80.0
) -> list[np.ndarray] | None:
    """The moving vehicles' shadows as the camera sees them on each ground plane: ``(H*W,)`` uint8 masks (255 =
    shadow), one per plane, or ``None`` when no vehicle moves within ``radius`` m of the camera.

    Each vehicle (``scene.moving`` rows of one ``scene.obj`` id, with a finite bounding box) casts the convex hull of
    its boxes' corners moved along the sun onto the plane; the polygon is clipped to the near plane, projected and
    filled antialiased (``cv2.LINE_AA``, 1/16 px): exact for the ground points it covers, so world-anchored.
    ``cam = (o, R, K, (W, H))``: camera center, camera-to-world rotation, intrinsics, image size."""
    o, R, K, (W, H) = cam
    mv = getattr(scene, "moving", None)
    if mv is None or not mv.any():
        return None
    rows = np.flatnonzero(mv & np.isfinite(scene.corners[:, 0, 0]))
    rows = rows[np.hypot(scene.center[rows, 0] - o[0], scene.center[rows, 2] - o[2]) < radius]
    if rows.size == 0:
        return None
    groups = getattr(scene, "obj", rows)[rows]
    masks = [np.zeros((H, W), np.uint8) for _ in planes]
    for gid in np.unique(groups).tolist():
        q = scene.corners[rows[groups == gid]].reshape(-1, 3)
        for mask, y in zip(masks, planes, strict=True):
            p = on_plane(q, y, sun)
            hull = cv2.convexHull(p[:, [0, 2]].astype(np.float32), returnPoints=False).ravel()
            poly = _clip_near((p[hull] - o) @ R, 0.05)
            if len(poly) < 3:
                continue
            uv = (poly[:, :2] / poly[:, 2:3]) * np.diag(K)[:2] + K[:2, 2]
            uv = np.round(np.clip(uv, -1e6, 1e6) * 16.0).astype(np.int32)
            cv2.fillConvexPoly(mask, uv, 255, cv2.LINE_AA, 4)
    return [m.ravel() for m in masks]


def _sample(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(N,)`` float32 in [0, 1] of the uint8 raster ``img`` at ``(mx, my)`` (texels; 0 outside)."""
    return _remap_points(img, mx, my, cv2.BORDER_CONSTANT).astype(np.float32) * np.float32(1.0 / 255.0)


def _remap_points(img: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples ``(N,)`` / ``(N, C)`` of ``img`` at the points ``(mx, my)`` (texels), through rows of 1024
    points (``cv2.remap`` maps must stay under 32767 columns)."""
    n, cols = mx.size, 1024
    rows = max((n + cols - 1) // cols, 1)
    pad = rows * cols - n
    ax = np.concatenate([mx.astype(np.float32), np.zeros(pad, np.float32)]).reshape(rows, cols)
    ay = np.concatenate([my.astype(np.float32), np.zeros(pad, np.float32)]).reshape(rows, cols)
    v = cv2.remap(img, ax, ay, cv2.INTER_LINEAR, borderMode=border, borderValue=0)
    return v.reshape((rows * cols,) + v.shape[2:])[:n]
