"""The network providers of the streaming runs follow the training conventions: snippet and pairwise pose networks
give ``T_{t-1,t}`` and ``T_{t+1,t}``; the depth provider gives ``(B, h, w)`` depth within the model's range."""

from __future__ import annotations

import numpy as np


def test_network_providers_follow_the_training_conventions():
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.geometry.se3 import pose_from_axis_angle
    from dlnet_cli.inference.predictor import NetworkDepth, NetworkPose
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel

    torch.manual_seed(0)
    snippets = np.random.default_rng(0).integers(0, 255, (2, 3, 64, 128, 3), dtype=np.uint8)
    x = torch.from_numpy(snippets).permute(0, 1, 4, 2, 3).float() / 255.0  # (B, 3, 3, H, W)
    for pose_input in ("snippet", "pairwise"):
        cfg = ModelConfig(height=64, width=128, variant="CC" if pose_input == "pairwise" else "LL",
                          pose_input=pose_input)
        model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
        T = NetworkPose(model)(snippets, [1, 2])
        with torch.inference_mode():
            if pose_input == "snippet":
                out = model.pose_net(x.reshape(2, 9, 64, 128)).double()
                ref = [pose_from_axis_angle(out[:, i, :3], out[:, i, 3:]) for i in range(2)]
            else:
                a = model.pose_net(torch.cat([x[:, 0], x[:, 1]], 1))[:, 0].double()
                b = model.pose_net(torch.cat([x[:, 1], x[:, 2]], 1))[:, 0].double()
                ref = [pose_from_axis_angle(a[:, :3], a[:, 3:], invert=True), pose_from_axis_angle(b[:, :3], b[:, 3:])]
        np.testing.assert_allclose(T[:, 0], ref[0].numpy(), atol=1e-6)
        np.testing.assert_allclose(T[:, 1], ref[1].numpy(), atol=1e-6)
        depth = NetworkDepth(model)(snippets[:, 1], [1, 2])
        assert depth.shape == (2, 64, 128) and depth.min() >= cfg.min_depth - 1e-6 and depth.max() <= cfg.max_depth
