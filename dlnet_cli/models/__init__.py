"""The networks: DLNet (variants LL, CL) and the Monodepth2 ResNet-18 baseline (CC), their weights files and
complexity.

| module | owns |
|---|---|
| `ssmlp.py` | SSMLP soft split (reference and fused), token-layout helpers |
| `attention.py` | Linformer attention (shared low-rank keys / values) |
| `blocks.py` | DLBlock and its `BlockOptions`, fused-path switch, initialisation |
| `dlnet.py`, `decoders.py` | the DLNet encoder; the DLNet depth and pose decoders |
| `resnet.py`, `monodepth.py` | ResNet-18 encoder and Monodepth2's decoders (the CC baseline) |
| `build.py` | `build_depth_net` / `build_pose_net` from a `ModelConfig`; `disp_to_depth` |
| `weights.py` | safetensors weights with their model config; the bundled default |
| `complexity.py`, `benchmark.py` | parameters, MB, MACs; latency against the baseline |
"""
