"""Procedural driving scenes rendered with exact ground truth (depth, poses, intrinsics).

A drive is a camera moving forward at ``speed`` m/s, ``height`` m above a flat road that curves gently (random
curvature per seed), with small smooth pitch / yaw / roll noise. The scene is static and made of analytic primitives
that every pixel's ray is intersected with exactly (vectorised ray casting in numpy):

* the road plane ``y = height`` (world = first camera frame: x right, y down, z forward) with asphalt texture and
  lane markings; raised sidewalks (``y = height - curb``) with paving joints and curb faces, out to infinity;
* building blocks (oriented boxes) on both sides with bricks / windows, street lights (cylinders + boxes),
  trees (cylinder trunks + sphere crowns), parked cars (two boxes);
* sky at infinity (depth 0 in the ground truth), a color gradient over the world elevation of the ray.

Every color is a function of the world position and the surface only (world-anchored procedural textures, Lambert
+ ambient lighting with a fixed sun): warping frame t+1 onto frame t with the ground-truth depth, relative pose and
K reproduces frame t up to resampling. Textures are pre-filtered by the pixel footprint (mip-mapped noise,
box-filtered stripes) so that they do not alias. Surfaces farther than ``ZFAR`` m are not drawn.

Same seed, same drive; different seeds give different layouts, curvature, palettes and textures. Seeds
``>= EVAL_SEED_MIN`` (1000) are reserved for evaluation: never train on them.

Modules, in the order of the data flow: :mod:`.path` (road center line, camera poses), :mod:`.layout` (road
cross-section), :mod:`.scene` (buildings, street lights, trees, parked cars), :mod:`.textures` (filtered noise and
stripes), :mod:`.raycast` (ray / primitive and ground intersections), :mod:`.shading` (materials, light, sky),
:mod:`.drive` (:class:`SynthDrive`), :mod:`.writer` (:func:`render_drive`); :mod:`.constants`.

>>> drive = SynthDrive(seed=1, frames=3, size=(64, 32))
>>> rgb, depth = drive.render(1)
>>> rgb.shape, rgb.dtype.name, depth.shape, depth.dtype.name, drive.K.shape, drive.pose(0).tolist()[0]
((32, 64, 3), 'uint8', (32, 64), 'float32', (3, 3), [1.0, 0.0, 0.0, 0.0])
"""

from __future__ import annotations

from dlnet_cli.synth.constants import EVAL_SEED_MIN, GENERATOR_VERSION, ZFAR
from dlnet_cli.synth.drive import SynthDrive
from dlnet_cli.synth.writer import render_drive

__all__ = ["GENERATOR_VERSION", "EVAL_SEED_MIN", "ZFAR", "SynthDrive", "render_drive"]
