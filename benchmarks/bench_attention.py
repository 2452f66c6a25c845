"""The LL depth net's shared-key attention on this CPU: PyTorch's fused kernel against blockwise formulations.

    python benchmarks/bench_attention.py [--threads 2] [--runs 20]

For every attention shape of the LL depth net at 416x128 (tokens x heads queries of ``dim_head`` dimensions against
the 64 projected keys of Linformer's single shared key/value head), the median ms of:

* ``sdpa``: ``scaled_dot_product_attention`` with the queries of all heads side by side (what the model runs);
* ``matmul``: scores by one matmul, ``softmax``, a second matmul;
* ``blockdiag``: the heads' keys as one block-diagonal matrix, so both products are wide GEMMs, softmax per
  64-column group, in chunks of 1024 tokens;
* ``shifted-exp``: no max pass: each row shifted by the Cauchy-Schwarz bound ``|q| max|k| / sqrt(d)`` folded into
  the first product as an extra column, ``exp`` in place, numerators and the denominators from one second product
  (chunks of 4096 rows);
* ``exp only``: ``torch.exp`` over as many scores as the attention has (a floor for any exact formulation).

Every formulation is checked against ``sdpa`` (max abs difference printed).
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F

from dlnet_cli.models.benchmark import median_ms

# (tokens, heads, dim_head) of the LL depth net's DLBlocks at 416x128: decoder 0, decoder 1, encoder 1, encoder 2 /
# decoder 2, encoder 3 / decoder 3, encoder 4 / decoder 4 (the last three twice)
SHAPES = [(13312, 8, 2), (3328, 8, 4), (3328, 8, 8), (832, 8, 8), (832, 8, 8), (208, 8, 16), (208, 8, 16),
          (52, 8, 32), (52, 8, 32)]
KEYS = 64


def sdpa(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """``q (M, d)`` against keys = values ``k (n, d)`` -> ``(M, d)`` (the model's call)."""
    return F.scaled_dot_product_attention(q[None, None], k[None, None], k[None, None])[0, 0]


def matmul_softmax(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    s = (q @ k.t()).mul_(q.shape[1] ** -0.5)
    return torch.softmax(s, -1) @ k


def blockdiag(q: torch.Tensor, k: torch.Tensor, heads: int, chunk: int = 1024) -> torch.Tensor:
    """``q (N, heads*d)``: both products as wide GEMMs against block-diagonal key matrices."""
    n, d = q.shape[0], k.shape[1]
    eye = torch.eye(heads)
    kt = torch.kron(eye, k.t().contiguous()) * d**-0.5  # (heads*d, heads*n_keys)
    v = torch.kron(eye, k)  # (heads*n_keys, heads*d)
    out = torch.empty(n, heads * d)
    for s in range(0, n, chunk):
        p = torch.softmax((q[s:s + chunk] @ kt).view(-1, heads, k.shape[0]), -1)
        torch.mm(p.view(-1, heads * k.shape[0]), v, out=out[s:s + chunk])
    return out


def shifted_exp(q: torch.Tensor, k: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
    m, d = q.shape
    scale = d**-0.5
    bound = torch.linalg.vector_norm(q, dim=1, keepdim=True).mul_(-k.norm(dim=1).amax() * scale)
    qa = torch.cat((q, bound), 1)  # (M, d + 1)
    ka = torch.cat((k.t() * scale, torch.ones(1, k.shape[0])), 0)  # (d + 1, n)
    vt = torch.cat((k, torch.ones(k.shape[0], 1)), 1).t().contiguous()  # (d + 1, n): values | ones
    acc = torch.empty(d + 1, m)
    for s in range(0, m, chunk):
        e = torch.mm(qa[s:s + chunk], ka).exp_()
        torch.mm(vt, e.t(), out=acc[:, s:s + chunk])
    return (acc[:d] / acc[d:]).t()


NAMES = ["sdpa", "matmul", "blockdiag", "shifted-exp", "exp only"]


def bench_shape(tokens: int, heads: int, d: int, runs: int) -> tuple[dict[str, float], float]:
    """Median ms of each formulation for one attention shape, and the largest difference from ``sdpa``."""
    q = torch.randn(tokens, heads * d)
    k = torch.randn(KEYS, d)
    qr = q.view(tokens * heads, d)
    fns = {
        "sdpa": lambda: sdpa(qr, k),
        "matmul": lambda: matmul_softmax(qr, k),
        "blockdiag": lambda: blockdiag(q, k, heads).view(-1, d),
        "shifted-exp": lambda: shifted_exp(qr, k),
    }
    ref = fns["sdpa"]()
    diff = max(float((fn() - ref).abs().max()) for fn in fns.values())
    ms = {name: median_ms(fn, runs) for name, fn in fns.items()}
    scores, buf = -5 * torch.rand(tokens * heads, KEYS), torch.empty(tokens * heads, KEYS)
    ms["exp only"] = median_ms(lambda: torch.exp(scores, out=buf), runs)
    return ms, diff


@torch.inference_mode()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"{args.threads} threads, torch {torch.__version__}, median of {args.runs} runs, ms\n")
    print("| tokens x heads, dim_head | " + " | ".join(NAMES) + " | max abs diff vs sdpa |")
    print("|---" * (len(NAMES) + 2) + "|")
    totals = dict.fromkeys(NAMES, 0.0)
    for tokens, heads, d in SHAPES:
        ms, diff = bench_shape(tokens, heads, d, args.runs)
        for name in NAMES:
            totals[name] += ms[name]
        print(f"| {tokens} x {heads}, {d} | " + " | ".join(f"{ms[n]:.2f}" for n in NAMES) + f" | {diff:.1e} |")
    print("| **all** | " + " | ".join(f"**{totals[n]:.1f}**" for n in NAMES) + " | |")


if __name__ == "__main__":
    main()
