#!/usr/bin/env python3
"""Time the attack loops on CPU (or CUDA): one PQGD iteration against its floor and a naive step; AQP steps/s.

Per model, in one run, median of ``--repeats`` after ``--warmup`` untimed calls;
the three batch-1 cases are timed round-robin (so load drift on a shared host
hits them alike), the AQP step afterwards on its own:

* ``pqgd``         — one iteration of ``qfaap.pqgd.pqgd`` (frozen parameters, ``autograd.grad`` on the input);
* ``fwd+in-bwd``   — forward + input-only backward of the same objective alone, nothing else
                     (the floor a PQGD iteration cannot beat);
* ``weight-grads`` — the same step with trainable parameters and ``loss.backward()``, as the
                     reference code does it (what a naive implementation pays);
* ``aqp-step``     — one optimisation step of ``optimize-aqp`` at ``--aqp-batch`` (paste at random
                     placements, forward, paper loss, backward to the patch, AMSGrad Adam, clamp),
                     reported as steps per second.

Printed ratios: ``pqgd / fwd+in-bwd`` (target <= 1.05) and ``weight-grads / pqgd``
(target >= 1.4). Untrained weights (timing does not depend on them); each
model at its own input size; ``channels_last`` as the CLI uses on CPU.

    OMP_NUM_THREADS=1 python scripts/bench_attack.py --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from qfaap.aqp import aqp_loss, masked_mean, normalize_quality, sample_placements, apply_patch
from qfaap.device import resolve_device
from qfaap.models import create_model, list_models
from qfaap.models.base import frozen
from qfaap.pqgd import pqgd


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _objective(model, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return -masked_mean(normalize_quality(model(x).quality), mask).sum()


def input_grad_only(model, x0: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Forward + input-only backward of the PQGD objective (model already frozen by the caller)."""
    x = x0.detach().requires_grad_(True)
    (g,) = torch.autograd.grad(_objective(model, x, mask), x)
    return g


def weight_grad_step(model, x0: torch.Tensor, mask: torch.Tensor, step: float = 0.008, eps: float = 8 / 255):
    """One step as the reference does it: trainable weights, backward() into every .grad."""
    x = x0.clone().requires_grad_(True)
    loss = _objective(model, x, mask)
    model.zero_grad(set_to_none=False)
    loss.backward()
    with torch.no_grad():
        cand = (x - step * x.grad.sign()).clamp(x0 - eps, x0 + eps).clamp(0, 1)
        return torch.where(mask, cand, x0)


def time_cases(cases: dict, device: torch.device, warmup: int, repeats: int) -> dict[str, float]:
    """Median seconds per call of each case, timed round-robin."""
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


def bench_model(name: str, device: torch.device, *, batch: int, aqp_batch: int, channels_last: bool,
                warmup: int, repeats: int) -> dict[str, float]:
    torch.manual_seed(0)
    model = create_model(name, in_channels=3).to(device).eval()
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)
    s = model.input_size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    mask = torch.zeros(batch, 1, s, s, dtype=torch.bool, device=device)
    mask[:, :, s // 4: 3 * s // 4, s // 4: 3 * s // 4] = True

    images = torch.rand(aqp_batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    patch = torch.rand(3, s, s, generator=g).to(device).requires_grad_(True)
    opt = torch.optim.Adam([patch], lr=0.03, amsgrad=True)
    gp = torch.Generator().manual_seed(1)

    def aqp_step():
        with frozen(model):
            patched, m = apply_patch(images, patch, sample_placements(aqp_batch, generator=gp).to(device))
            loss = aqp_loss(model(patched.contiguous(memory_format=fmt)).quality, m, patch).total
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            with torch.no_grad():
                patch.clamp_(0.0, 1.0)

    def floor():
        with frozen(model):
            input_grad_only(model, rgb, mask)

    cases = {
        "pqgd": lambda: pqgd(model, rgb, mask, iters=1),
        "fwd+in-bwd": floor,
        "weight-grads": lambda: weight_grad_step(model, rgb, mask),
    }
    res = time_cases(cases, device, warmup, repeats)
    # timed on its own: its batch-8 buffers, freed between calls, would bill page faults to the next case
    res.update(time_cases({"aqp-step": aqp_step}, device, warmup, repeats))
    return {"size": s, **res}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=["grconvnet", "ggcnn"], choices=list_models())
    ap.add_argument("--batch", type=int, default=1, help="batch of the PQGD cases")
    ap.add_argument("--aqp-batch", type=int, default=8, help="batch of the AQP optimisation step")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--nchw", action="store_true", help="keep NCHW (default: channels_last, as the CLI)")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    layout = "nchw" if args.nchw else "channels_last"
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, {layout}, "
          f"PQGD batch {args.batch}, AQP batch {args.aqp_batch}, median of {args.repeats}")
    header = (f"{'model':<10} {'size':>4} {'pqgd ms':>9} {'fwd+in-bwd ms':>14} {'weight-grads ms':>16} "
              f"{'pqgd/floor':>10} {'wgrad/pqgd':>10} {'AQP steps/s':>11}")
    print(header)
    print("-" * len(header))
    for name in args.models:
        r = bench_model(name, device, batch=args.batch, aqp_batch=args.aqp_batch, channels_last=not args.nchw,
                        warmup=args.warmup, repeats=args.repeats)
        print(f"{name:<10} {r['size']:>4} {1000 * r['pqgd']:>9.1f} {1000 * r['fwd+in-bwd']:>14.1f} "
              f"{1000 * r['weight-grads']:>16.1f} {r['pqgd'] / r['fwd+in-bwd']:>10.3f} "
              f"{r['weight-grads'] / r['pqgd']:>10.2f} {1 / r['aqp-step']:>11.3f}", flush=True)
    print("targets: pqgd/floor <= 1.05, wgrad/pqgd >= 1.4")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
