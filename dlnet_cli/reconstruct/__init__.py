"""The depth and reconstruct runs: frames -> depth / pose providers -> metric scale -> trajectory -> outputs,
streaming (constant memory whatever the video length).

| module | owns |
|---|---|
| `stream.py` | the streaming core: providers, snippet-pose averaging, trajectory chaining, per-size preprocessing |
| `scale.py` | metric scale: GPS speed, flat road of known camera height, road-plane gate, running-median smoothers |
| `pose_refiner.py` | per step: photometric refinement, its checks, the essential-matrix fallback, run.json records |
| `refine.py` | the photometric Gauss-Newton (SE(3) + road plane) over an image pyramid, the training-loss score |
| `twoview.py` | OpenCV two-view geometry: ORB matches, essential matrix, relative rotation |
| `depth_run.py` | `dlnet depth`: per-frame depth files, depth.mp4, run.json |
| `reconstruct_run.py` | `dlnet reconstruct`: trajectory files, fused cloud, mesh, ATE, run.json |
| `fusion.py` | depth filtering, streaming voxel fusion (spilled to disk), TSDF mesh |
| `previews.py` | preview_depth.png, preview_bev.png, trajectory.ply |
| `run_info.py` | the run.json parts both runs share |
"""
