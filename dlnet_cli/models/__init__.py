"""DLNet networks (LL, CL, CC variants): build with :func:`build_depth_net` / :func:`build_pose_net`."""

from dlnet_cli.models.build import DepthNet, PoseNet, build_depth_net, build_pose_net, disp_to_depth

__all__ = ["DepthNet", "PoseNet", "build_depth_net", "build_pose_net", "disp_to_depth"]
