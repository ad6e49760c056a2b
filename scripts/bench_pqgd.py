#!/usr/bin/env python3
"""Time one PQGD step per image for zoo models: frozen vs trainable weights, NCHW vs channels_last.

Cases (each the median of ``--repeats`` timed steps after ``--warmup`` untimed ones):

* ``frozen``          — ``qfaap.pqgd.pqgd`` (parameters frozen, ``autograd.grad`` on the input only);
* ``weight-grads``    — the reference code's style: parameters trainable, ``loss.backward()``,
                        so every step also computes (and accumulates) weight gradients;
* each with ``channels_last`` off and on (model weights and input in NHWC).

Ratios are against ``frozen`` NCHW of the same model. Untrained weights: the
timing does not depend on them.

    OMP_NUM_THREADS=2 python scripts/bench_pqgd.py --models ggcnn grconvnet tf_grasp --batch 1
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from qfaap.aqp import masked_mean, normalize_quality
from qfaap.device import resolve_device
from qfaap.models import create_model, list_models
from qfaap.pqgd import pqgd


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def weight_grad_step(model, x0: torch.Tensor, mask: torch.Tensor, step: float = 0.008, eps: float = 8 / 255):
    """One step as the reference does it: trainable weights, backward() into every .grad."""
    x = x0.clone().requires_grad_(True)
    loss = -masked_mean(normalize_quality(model(x).quality), mask).sum()
    model.zero_grad(set_to_none=False)
    loss.backward()
    with torch.no_grad():
        cand = (x - step * x.grad.sign()).clamp(x0 - eps, x0 + eps).clamp(0, 1)
        return torch.where(mask, cand, x0)


def time_cases(cases: dict, device: torch.device, warmup: int, repeats: int) -> dict[str, float]:
    """Median seconds per call of each case, timed round-robin so load drift on a shared host hits all alike."""
    for fn in cases.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for k, fn in cases.items():
            _sync(device)
            t0 = time.perf_counter()
            fn()
            _sync(device)
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=["ggcnn", "grconvnet", "tf_grasp"], choices=list_models())
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--size", type=int, default=None, help="input side (default: each model's input size)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="auto")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, batch {args.batch}")
    header = f"{'model':<11} {'size':>4} {'case':<14} {'layout':<13} {'ms/image':>9} {'ratio':>6}"
    print(header)
    print("-" * len(header))
    for name in args.models:
        torch.manual_seed(0)
        model = create_model(name).to(device).eval()
        s = args.size or model.input_size
        g = torch.Generator().manual_seed(0)
        rgb = torch.rand(args.batch, 3, s, s, generator=g).to(device)
        mask = torch.zeros(args.batch, 1, s, s, dtype=torch.bool, device=device)
        mask[:, :, s // 4: 3 * s // 4, s // 4: 3 * s // 4] = True
        models = {"nchw": model, "channels_last": create_model(name).to(device).eval()}
        models["channels_last"].load_state_dict(model.state_dict())
        models["channels_last"] = models["channels_last"].to(memory_format=torch.channels_last)
        inputs = {"nchw": rgb, "channels_last": rgb.contiguous(memory_format=torch.channels_last)}
        cases = {}
        for layout in ("nchw", "channels_last"):
            m, x = models[layout], inputs[layout]
            cases[("frozen", layout)] = lambda m=m, x=x: pqgd(m, x, mask, iters=1)
            cases[("weight-grads", layout)] = lambda m=m, x=x: weight_grad_step(m, x, mask)
        res = time_cases(cases, device, args.warmup, args.repeats)
        base = res[("frozen", "nchw")]
        for (case, layout), t in res.items():
            t /= args.batch
            print(f"{name:<11} {s:>4} {case:<14} {layout:<13} {1000 * t:>9.1f} {t * args.batch / base:>6.2f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
