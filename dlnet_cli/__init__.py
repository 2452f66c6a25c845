"""dlnet: dashcam video to metric depth maps, camera trajectories and colored point clouds (DLNet)."""

__version__ = "0.1.0"
