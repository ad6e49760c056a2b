#!/usr/bin/env python
"""Benchmark the grasp-model zoo on this machine: parameters, forward, forward+backward.

For every model (at its own input size: 300 for GG-CNN/GG-CNN2, 224 otherwise)
and each batch size, prints the median time per pass with channels_last off
and on. Forward runs in ``inference_mode`` and eval mode; forward+backward in
train mode with a loss on all four maps (one training step without the
optimiser). Warm-up passes are excluded; times use ``time.perf_counter`` (with
CUDA synchronisation on GPU).

    python scripts/bench_models.py                       # all models, batch 1 and 8, CPU
    python scripts/bench_models.py --models ggcnn grconvnet --batch-sizes 1 --threads 1
    python scripts/bench_models.py --device cuda --csv bench.csv
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qfaap.fileio import write_csv
from qfaap.models import compute_loss, create_model, list_models
from qfaap.runtime.device import resolve_device


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_passes(fn, device: torch.device, warmup: int, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_one(name: str, modality: str, batch: int, channels_last: bool, device: torch.device,
              warmup: int, repeats: int, size: int | None) -> dict:
    torch.manual_seed(0)
    model = create_model(name, modality=modality).to(device)
    s = size or model.input_size
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)
    rgb = torch.rand(batch, 3, s, s, device=device).contiguous(memory_format=fmt)
    depth = (0.5 + torch.rand(batch, 1, s, s, device=device)).contiguous(memory_format=fmt)
    target = torch.rand(batch, 4, s, s, device=device)

    def forward():
        with torch.inference_mode():
            model(rgb, depth)

    def forward_backward():
        model.zero_grad(set_to_none=True)
        compute_loss(model(rgb, depth), target)["loss"].backward()

    model.eval()
    fwd = time_passes(forward, device, warmup, repeats)
    model.train()
    fwd_bwd = time_passes(forward_backward, device, warmup, repeats)
    return {"model": name, "modality": modality, "input": s, "batch": batch, "channels_last": channels_last,
            "params": sum(p.numel() for p in model.parameters()),
            "forward_ms": round(1000 * fwd, 2), "forward_backward_ms": round(1000 * fwd_bwd, 2),
            "forward_ms_per_image": round(1000 * fwd / batch, 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=list_models(), choices=list_models())
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 8])
    p.add_argument("--modality", default="rgb", choices=["rgb", "depth", "rgbd"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--size", type=int, default=None, help="override every model's input size")
    p.add_argument("--csv", type=Path, default=None, help="also write the rows to this CSV")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine()
    print(f"# torch {torch.__version__}, {device} ({where}), {torch.get_num_threads()} threads, "
          f"modality {args.modality}, median of {args.repeats} after {args.warmup} warm-up")
    header = f"{'model':<11} {'input':>5} {'params':>11} {'batch':>5} {'ch_last':>7} {'fwd ms':>10} " \
             f"{'fwd/img ms':>10} {'fwd+bwd ms':>11}"
    print(header)
    print("-" * len(header))
    rows = []
    for name in args.models:
        for batch in args.batch_sizes:
            for cl in (False, True):
                r = bench_one(name, args.modality, batch, cl, device, args.warmup, args.repeats, args.size)
                rows.append(r)
                print(f"{r['model']:<11} {r['input']:>5} {r['params']:>11,} {r['batch']:>5} {str(cl):>7} "
                      f"{r['forward_ms']:>10.1f} {r['forward_ms_per_image']:>10.1f} {r['forward_backward_ms']:>11.1f}",
                      flush=True)
    if args.csv:
        write_csv(args.csv, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
