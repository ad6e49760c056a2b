#!/usr/bin/env python3
"""Time the attack loops on CPU (or CUDA), and each network pass at fp32 against bf16 autocast.

Per model, in one run, median of ``--repeats`` after ``--warmup`` untimed calls.

1. The attack loops at fp32 (``--no-floor`` skips them). The three batch-1
   cases are timed round-robin (so load drift on a shared host hits them
   alike), the AQP step afterwards on its own:

   * ``pqgd``         — one iteration of ``qfaap.pqgd.pqgd`` (frozen parameters, ``autograd.grad`` on the input);
   * ``fwd+in-bwd``   — forward + input-only backward of the same objective alone, nothing else
                        (the floor a PQGD iteration cannot beat);
   * ``weight-grads`` — the same step with trainable parameters and ``loss.backward()``, as the
                        reference code does it (what a naive implementation pays);
   * ``aqp-step``     — one optimisation step of ``optimize-aqp`` at ``--aqp-batch`` (paste at random
                        placements, forward, paper loss, backward to the patch, AMSGrad Adam, clamp),
                        reported as steps per second.

   Printed ratios: ``pqgd / fwd+in-bwd`` (target <= 1.05) and ``weight-grads / pqgd``
   (target >= 1.4).

2. Precision (``--precisions``, default ``fp32 bf16``; ``auto`` is resolved
   and named): milliseconds of a PQGD step at ``--batch``, an AQP step at
   ``--aqp-batch``, a training step (``qfaap.training.loop.train_step``) at
   ``--train-batch``, one policy frame with the four methods original,
   original-sz, qfaap and noise-sz at N = ``--policy-iters``, and the deployed
   policy (qfaap alone) at the same N, each with the speed-up of every
   precision over the first one. The precisions of one case are timed
   round-robin.

3. With CUDA: AQP&PQGD at N = 1 (paste, one PQGD step, prediction) in seconds
   per frame on the GPU for GR-ConvNet, batch 1, at fp32 and at ``auto``
   (the goal is 0.010 s; the paper reports 0.031 s on an RTX 4090).

4. ``--compile`` (``--no-compile`` skips it: compiling takes tens of seconds
   per model): milliseconds of a PQGD step at ``--batch`` and the first
   precision, with the network eager and through ``torch.compile``
   (``qfaap.runtime.compile``; the sign step stays eager in both), timed
   round-robin; the seconds the first compiled step spent compiling; and the
   share of the masked pixels whose step has the same sign in both.

Untrained weights (timing does not depend on them); each model at its own
input size unless ``--size``; ``channels_last`` as the CLI uses on CPU.
``--quick`` shrinks everything (48 px, narrow models, one repeat) to check
that the script runs, not to measure.

    OMP_NUM_THREADS=2 python scripts/bench_attack.py --threads 2
"""

from __future__ import annotations

import argparse
import statistics
import time

import copy
import math
from typing import Sequence

import numpy as np
import torch

from qfaap.attack.loss import aqp_loss
from qfaap.attack.patch import apply_patch, paste_in_mask, sample_placements
from qfaap.attack.pqgd import pqgd
from qfaap.models import create_model, list_models
from qfaap.models.base import frozen
from qfaap.policy.config import PolicyConfig
from qfaap.policy.grasp_policy import QfaapPolicy
from qfaap.quality import masked_mean, normalize_quality
from qfaap.runtime.compile import compile_network
from qfaap.runtime.device import resolve_device
from qfaap.runtime.precision import PRECISIONS, describe, network, resolve_precision
from qfaap.training.loop import train_step

FOUR_METHODS = ("original", "original-sz", "qfaap", "noise-sz")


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


def _model(name: str, device: torch.device, size: int | None, channel_size: int | None, fmt):
    torch.manual_seed(0)
    kw = {} if size is None else {"input_size": size}
    if channel_size is not None:
        kw["channel_size"] = channel_size
    return create_model(name, in_channels=3, **kw).to(device).eval().to(memory_format=fmt)


def bench_model(name: str, device: torch.device, *, batch: int, aqp_batch: int, channels_last: bool,
                warmup: int, repeats: int, size: int | None = None, channel_size: int | None = None
                ) -> dict[str, float]:
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = _model(name, device, size, channel_size, fmt)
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


def _frame(s: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A grey table with a few coloured blocks and a disc-shaped hand: ``(rgb uint8, hand mask)``."""
    rng = np.random.default_rng(seed)
    img = np.full((s, s, 3), 110, np.uint8)
    for _ in range(4):
        r, c = rng.integers(0, s - s // 5, size=2)
        img[r:r + s // 5, c:c + s // 5] = rng.integers(0, 255, size=3)
    rr, cc = np.mgrid[:s, :s]
    return img, (rr - s // 2) ** 2 + (cc - s // 3) ** 2 <= (s // 8) ** 2


def bench_precisions(name: str, device: torch.device, precisions: Sequence[str], *, batch: int, aqp_batch: int,
                     train_batch: int, policy_iters: int, channels_last: bool, warmup: int, repeats: int,
                     size: int | None = None, channel_size: int | None = None
                     ) -> tuple[int, dict[str, dict[str, float]]]:
    """The input side, and the median seconds of each case (rows) at each resolved precision (columns)."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = _model(name, device, size, channel_size, fmt)
    s = model.input_size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    mask = torch.zeros(batch, 1, s, s, dtype=torch.bool, device=device)
    mask[:, :, s // 4: 3 * s // 4, s // 4: 3 * s // 4] = True
    images = torch.rand(aqp_batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    patch = torch.rand(3, s, s, generator=g).to(device).requires_grad_(True)
    opt = torch.optim.Adam([patch], lr=0.03, amsgrad=True)
    gp = torch.Generator().manual_seed(1)
    net = copy.deepcopy(model).train()
    net_opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    t_rgb = torch.rand(train_batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    t_target = torch.rand(train_batch, 4, s, s, generator=g).to(device)
    frame, hand = _frame(s)
    policies = {p: QfaapPolicy(model, patch.detach(), PolicyConfig(pqgd_iters=policy_iters, precision=p,
                                                                   min_quality=-math.inf), device=device)
                for p in precisions}

    def aqp_step(p: str):
        with frozen(model):
            patched, m = apply_patch(images, patch, sample_placements(aqp_batch, generator=gp).to(device))
            loss = aqp_loss(network(model, patched.contiguous(memory_format=fmt), precision=p).quality, m,
                            patch).total
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            with torch.no_grad():
                patch.clamp_(0.0, 1.0)

    makers = {
        f"PQGD step (batch {batch})": lambda p: (lambda: pqgd(model, rgb, mask, iters=1, precision=p)),
        f"AQP step (batch {aqp_batch})": lambda p: (lambda: aqp_step(p)),
        f"training step (batch {train_batch})": lambda p: (
            lambda: train_step(net, net_opt, t_rgb, None, t_target, precision=p)),
        f"policy frame, 4 methods, N={policy_iters}": lambda p: (
            lambda: policies[p].run(frame, None, hand, methods=FOUR_METHODS)),
        f"policy frame, qfaap, N={policy_iters}": lambda p: (
            lambda: policies[p].run(frame, None, hand, methods=("qfaap",))),
    }
    return s, {case: time_cases({p: make(p) for p in precisions}, device, warmup, repeats)
               for case, make in makers.items()}


def gpu_frame_seconds(device: torch.device, precisions: Sequence[str], *, size: int | None, channel_size: int | None,
                      warmup: int, repeats: int) -> dict[str, float]:
    """AQP&PQGD N=1 (paste, one PQGD step, prediction), batch 1, GR-ConvNet on ``device``: seconds per frame."""
    model = _model("grconvnet", device, size, channel_size, torch.contiguous_format)
    s = model.input_size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(1, 3, s, s, generator=g).to(device)
    patch = torch.rand(3, s, s, generator=g).to(device)
    mask = torch.zeros(1, 1, s, s, dtype=torch.bool, device=device)
    mask[:, :, s // 4: 3 * s // 4, s // 4: 3 * s // 4] = True

    def frame(p: str):
        def run():
            x = pqgd(model, paste_in_mask(rgb, patch, mask), mask, iters=1, precision=p)
            with torch.inference_mode():
                return network(model, x, precision=p).quality
        return run

    return time_cases({p: frame(p) for p in precisions}, device, warmup, repeats)


def bench_compile(name: str, device: torch.device, *, batch: int, precision: str, channels_last: bool, warmup: int,
                  repeats: int, size: int | None = None, channel_size: int | None = None) -> dict[str, float]:
    """A PQGD step with the network eager and compiled: median seconds of each, the compile seconds of the
    first compiled step, and the fraction of masked pixels whose step has the same sign."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = _model(name, device, size, channel_size, fmt)
    compiled = compile_network(model, True)   # the same module and weights: `model` itself stays eager
    s = model.input_size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(batch, 3, s, s, generator=g).to(device).contiguous(memory_format=fmt)
    mask = torch.zeros(batch, 1, s, s, dtype=torch.bool, device=device)
    mask[:, :, s // 4: 3 * s // 4, s // 4: 3 * s // 4] = True
    cases = {"eager": lambda: pqgd(model, rgb, mask, iters=1, precision=precision),
             "compiled": lambda: pqgd(compiled, rgb, mask, iters=1, precision=precision)}
    _sync(device)
    t0 = time.perf_counter()
    x_compiled = cases["compiled"]()   # compiles the forward and its input-gradient backward
    _sync(device)
    first = time.perf_counter() - t0
    x_eager = cases["eager"]()
    inside = mask.expand_as(rgb)
    same = ((x_eager - rgb).sign() == (x_compiled - rgb).sign())[inside].float().mean().item()
    res = time_cases(cases, device, warmup, repeats)
    return {"size": s, **res, "compile_s": max(first - res["compiled"], 0.0), "same_sign": same}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=["grconvnet", "ggcnn"], choices=list_models())
    ap.add_argument("--batch", type=int, default=1, help="batch of the PQGD cases")
    ap.add_argument("--aqp-batch", type=int, default=8, help="batch of the AQP optimisation step")
    ap.add_argument("--train-batch", type=int, default=8, help="batch of the training step")
    ap.add_argument("--policy-iters", type=int, default=5, help="PQGD iterations N of the policy frames")
    ap.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=PRECISIONS,
                    help="precisions to compare (auto is resolved on this machine); the first is the reference")
    ap.add_argument("--size", type=int, default=None, help="input side of every model (default: each model's own)")
    ap.add_argument("--channel-size", type=int, default=None, help="width of the models (default: theirs)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--nchw", action="store_true", help="keep NCHW (default: channels_last, as the CLI)")
    ap.add_argument("--no-floor", action="store_true", help="skip section 1 (the fp32 attack-loop floor)")
    ap.add_argument("--no-compile", action="store_true",
                    help="skip section 4 (--compile: eager against torch.compile; compiling takes tens of seconds)")
    ap.add_argument("--quick", action="store_true",
                    help="a tiny run that proves the script works: 48 px, channel size 8, no warm-up, one repeat")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.channel_size = args.size or 48, args.channel_size or 8
        args.warmup, args.repeats = 0, 1
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    layout = "nchw" if args.nchw else "channels_last"
    auto = resolve_precision("auto", device)
    precisions = list(dict.fromkeys(resolve_precision(p, device) for p in args.precisions))
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, {layout}, "
          f"PQGD batch {args.batch}, AQP batch {args.aqp_batch}, median of {args.repeats}; "
          f"--precision auto picks {describe(auto)} here")
    if not args.no_floor:
        header = (f"{'model':<10} {'size':>4} {'pqgd ms':>9} {'fwd+in-bwd ms':>14} {'weight-grads ms':>16} "
                  f"{'pqgd/floor':>10} {'wgrad/pqgd':>10} {'AQP steps/s':>11}")
        print(header)
        print("-" * len(header))
        for name in args.models:
            r = bench_model(name, device, batch=args.batch, aqp_batch=args.aqp_batch, channels_last=not args.nchw,
                            warmup=args.warmup, repeats=args.repeats, size=args.size,
                            channel_size=args.channel_size)
            print(f"{name:<10} {r['size']:>4} {1000 * r['pqgd']:>9.1f} {1000 * r['fwd+in-bwd']:>14.1f} "
                  f"{1000 * r['weight-grads']:>16.1f} {r['pqgd'] / r['fwd+in-bwd']:>10.3f} "
                  f"{r['weight-grads'] / r['pqgd']:>10.2f} {1 / r['aqp-step']:>11.3f}", flush=True)
        print("targets: pqgd/floor <= 1.05, wgrad/pqgd >= 1.4")

    ref = precisions[0]
    for name in args.models:
        size, res = bench_precisions(name, device, precisions, batch=args.batch, aqp_batch=args.aqp_batch,
                                     train_batch=args.train_batch, policy_iters=args.policy_iters,
                                     channels_last=not args.nchw, warmup=args.warmup, repeats=args.repeats,
                                     size=args.size, channel_size=args.channel_size)
        cols = "".join(f" {p + ' ms':>10}" for p in precisions)
        ratios = "".join(f" {ref + '/' + p:>10}" for p in precisions[1:])
        header = f"{name + f' ({size} px)':<38}{cols}{ratios}"
        print()
        print(header)
        print("-" * len(header))
        for case, t in res.items():
            print(f"{case:<38}" + "".join(f" {1000 * t[p]:>10.1f}" for p in precisions)
                  + "".join(f" {t[ref] / t[p]:>10.2f}" for p in precisions[1:]), flush=True)
    print("targets (CPU with native bf16, GR-ConvNet 224 px, 2 cores): PQGD step fp32/bf16 >= 3; deployed "
          "policy (qfaap, N=5) <= 300 ms; four-method frame <= 800 ms")

    if torch.cuda.is_available():
        gpu = torch.device("cuda")
        gpu_precisions = list(dict.fromkeys(["fp32", resolve_precision("auto", gpu)]))
        res = gpu_frame_seconds(gpu, gpu_precisions, size=args.size, channel_size=args.channel_size,
                                warmup=max(args.warmup, 3), repeats=max(args.repeats, 10))
        print()
        print(f"GPU {torch.cuda.get_device_name(gpu)}: GR-ConvNet AQP&PQGD N=1, batch 1: "
              + ", ".join(f"{describe(p)} {res[p]:.4f} s/frame" for p in gpu_precisions)
              + " (goal <= 0.010 s; the paper: 0.031 s on an RTX 4090)")

    if not args.no_compile:
        print_compile(args, device, ref)
    return 0


def print_compile(args: argparse.Namespace, device: torch.device, precision: str) -> None:
    """Section 4: a PQGD step eager against compiled, per model."""
    print()
    print(f"--compile: a PQGD step (batch {args.batch}, {describe(precision)}), network eager against "
          f"torch.compile, median of {args.repeats}")
    header = (f"{'model':<10} {'size':>4} {'eager ms':>9} {'compiled ms':>11} {'eager/compiled':>14} "
              f"{'compile s':>9} {'same sign':>9}")
    print(header)
    print("-" * len(header))
    for name in args.models:
        r = bench_compile(name, device, batch=args.batch, precision=precision, channels_last=not args.nchw,
                          warmup=args.warmup, repeats=args.repeats, size=args.size, channel_size=args.channel_size)
        print(f"{name:<10} {r['size']:>4} {1000 * r['eager']:>9.1f} {1000 * r['compiled']:>11.1f} "
              f"{r['eager'] / r['compiled']:>14.2f} {r['compile_s']:>9.1f} {100 * r['same_sign']:>8.1f}%", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
