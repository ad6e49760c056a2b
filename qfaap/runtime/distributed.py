"""torchrun process groups, shared by training and the AQP optimiser: join, reduce, broadcast, leave.

Without ``WORLD_SIZE`` > 1 every helper is a no-op on one process, so the
same loop runs on a laptop and under ``torchrun``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as torch_dist
from torch import Tensor


@dataclass(frozen=True)
class DistContext:
    """This process's place in the torchrun group (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device_name: str | None) -> tuple[DistContext, torch.device]:
    """Join the process group torchrun describes (if any) and pick this rank's device."""
    from .device import resolve_device

    world = int(os.environ.get("WORLD_SIZE", "1"))
    device = resolve_device(device_name)
    if world <= 1:
        return DistContext(), device
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not torch_dist.is_initialized():
        torch_dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistContext(rank, world, local), device


def all_reduce_values(values: list[float], ctx: DistContext, device: torch.device) -> list[float]:
    """The element-wise sum of ``values`` over the ranks (``values`` itself on one process)."""
    if not ctx.enabled:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    torch_dist.all_reduce(t)
    return t.tolist()


def broadcast_object(obj: Any, ctx: DistContext) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not ctx.enabled:
        return obj
    box = [obj]
    torch_dist.broadcast_object_list(box, src=0)
    return box[0]


def barrier(ctx: DistContext) -> None:
    """Wait for every rank."""
    if ctx.enabled:
        torch_dist.barrier()


def cleanup_distributed() -> None:
    """Leave the process group, if one was joined."""
    if torch_dist.is_available() and torch_dist.is_initialized():
        torch_dist.destroy_process_group()


def all_reduce_sum(t: Tensor, ctx: DistContext | None) -> Tensor:
    """Sum ``t`` in place over the torchrun ranks of ``ctx`` (a :class:`DistContext`)."""
    if ctx is not None and ctx.enabled:
        torch_dist.all_reduce(t, op=torch_dist.ReduceOp.SUM)
    return t
