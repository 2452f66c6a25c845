"""Pure, batched camera geometry; everything else builds on it and it imports nothing of the package but errors.

Conventions: camera frame x right, y down, z forward; depth is the z coordinate in meters (0 = invalid); pixel
centers at integer coordinates; poses are 4x4 matrices, ``T_a_b`` maps points of frame b into frame a.

| module | owns |
|---|---|
| `camera.py` | `Intrinsics` (pinhole K + size + distortion), exact crop / resize, `scale_intrinsics`, FOV guess |
| `projection.py` | pixel grid, back-projection (torch and numpy), projection |
| `se3.py` | rigid transforms in torch (batched, differentiable): axis-angle poses, compose, invert, transform |
| `se3_numpy.py` | rigid transforms in NumPy for trajectories: inverse, transform, rotation angle, mean of estimates |
| `warp.py` | view synthesis: warp a source image onto the target camera with depth, pose and K |
| `normals.py` | 8-neighbour surface normals of back-projected depth |
| `quaternion.py` | rotation matrix <-> unit quaternion (TUM trajectories) |
"""
