"""Training a grasp network of the zoo: one loop for CPU, one GPU and DistributedDataParallel.

The defaults are the paper's setup (Section IV-A): Adam with a fixed learning
rate of 1e-3, batch 8, 50 epochs, random zoom and rotation except on
Jacquard, 224×224 inputs (300 for GG-CNN/GG-CNN2), image-wise 90/10 split
after a seeded shuffle, O-ACC on the held-out 10 % after every epoch.

The network runs at ``cfg.precision`` (``auto``: bf16 autocast where the
hardware has it, see :mod:`qfaap.runtime.precision`); the losses, the optimiser and
the weights stay fp32.
With ``cfg.compile`` the training forward runs through ``torch.compile``
(:mod:`qfaap.runtime.compile`); the optimiser step and the held-out pass stay
eager, and the checkpoints hold the plain weights.

A run folder holds ``config.yaml`` (the resolved config, with the precision
that ran in place of ``auto``), ``metrics.csv`` (one
row per epoch), ``best.pt`` (highest held-out O-ACC) and ``last.pt``. ``last.pt``
is rewritten every ``checkpoint_every`` optimiser steps and at each epoch end,
with the optimiser and RNG states, the epoch, the step inside the epoch and
the metrics history, so a killed run resumed with ``resume=True`` continues
from the same sampler position and ends with the same number of optimiser
steps as an uninterrupted one. Every file is written atomically.

Under ``torchrun`` (``WORLD_SIZE`` > 1) the loop uses DistributedDataParallel
(NCCL on CUDA, gloo on CPU), each rank reads its own share of every batch
position, metrics are reduced across ranks and only rank 0 writes files.

``cfg.mix`` adds the training splits of further datasets to the main one's
(:mod:`qfaap.training.mix`); the held-out scoring stays on the main dataset.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Sampler, Subset

from ..config import config_to_yaml
from ..errors import CheckpointError, ConfigError
from ..fileio import atomic_write_text, write_csv
from ..runtime.distributed import DistContext, all_reduce_values, barrier, broadcast_object, setup_distributed
from .config import TrainConfig, epoch_lr, mix_sources, parse_mix_spec, resolved_augment, validate_config
from .mix import SourcePart, build_train_set, describe_parts


# --------------------------------------------------------------------------- sampling


class ResumableDistributedSampler(Sampler[int]):
    """A distributed sampler with an epoch length in batches and a start position.

    Epoch ``e`` draws a global order from ``seed`` and ``e`` alone (successive
    permutations of the dataset, as many as ``steps`` batches of
    ``batch_size × world_size`` need), so every rank and every resumed run
    sees the same order. Global batch ``j`` gives rank ``r`` the slice
    ``[r·B, (r+1)·B)`` of its ``B·world_size`` indices. ``set_epoch(e, start)``
    skips the first ``start`` batches, which is how a resumed run continues
    mid-epoch.
    """

    def __init__(self, n: int, batch_size: int, steps: int, *, seed: int = 0, rank: int = 0,
                 world_size: int = 1):
        if n < 1:
            raise ValueError("cannot sample from an empty dataset")
        self.n, self.batch_size, self.steps = n, batch_size, steps
        self.seed, self.rank, self.world_size = seed, rank, world_size
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start_step: int = 0) -> None:
        if not 0 <= start_step <= self.steps:
            raise ValueError(f"start step {start_step} outside the epoch's {self.steps} steps")
        self.epoch, self.start = epoch, start_step

    def global_order(self) -> Tensor:
        need = self.steps * self.batch_size * self.world_size
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        perms = [torch.randperm(self.n, generator=g) for _ in range(math.ceil(need / self.n))]
        return torch.cat(perms)[:need]

    def __iter__(self) -> Iterator[int]:
        b, w = self.batch_size, self.world_size
        order = self.global_order().view(self.steps, w, b)[self.start:, self.rank]
        return iter(order.reshape(-1).tolist())

    def __len__(self) -> int:
        return (self.steps - self.start) * self.batch_size


# --------------------------------------------------------------------------- RNG state


def rng_state() -> dict[str, Any]:
    """Torch, CUDA, NumPy and Python RNG states as plain data (loadable with weights_only)."""
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# --------------------------------------------------------------------------- evaluation


@torch.inference_mode()
def evaluate(model: nn.Module, loader: DataLoader, device: torch.device, *, loss: str = "smooth_l1",
             ctx: DistContext = DistContext(), channels_last: bool = False,
             precision: str = "fp32") -> dict[str, float]:
    """Held-out loss and O-ACC (top-1 grasp, IoU > 0.25 and angle within 30°), reduced across ranks.

    The network runs at ``precision`` (:mod:`qfaap.runtime.precision`); loss and decoding are fp32.
    """
    from ..grasp import decode_grasps
    from ..metrics import grasp_success
    from ..models.base import compute_loss
    from ..runtime.precision import network

    was_training = model.training
    model.eval()
    hits = count = loss_sum = 0.0
    for batch in loader:
        rgb, depth, target = _to_device(batch, device, channels_last)
        maps = network(model, rgb, depth, precision=precision, device=device)
        loss_sum += float(compute_loss(maps, target, loss)["loss"]) * rgb.shape[0]
        width_scale = rgb.shape[-1] / 2
        grasps = decode_grasps(*maps, width_scale=width_scale, k=1)
        for pred, gt in zip(grasps, batch["rects"]):
            hits += grasp_success(pred, gt.numpy())
            count += 1
    model.train(was_training)
    hits, count, loss_sum = all_reduce_values([hits, count, loss_sum], ctx, device)
    if count == 0:
        raise ConfigError("the held-out split gave no images to score")
    return {"o_acc": hits / count, "val_loss": loss_sum / count, "val_images": int(count)}


def _to_device(batch: dict[str, Any], device: torch.device, channels_last: bool) -> tuple[Tensor, Tensor, Tensor]:
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    nb = device.type == "cuda"
    rgb = batch["rgb"].to(device, non_blocking=nb).contiguous(memory_format=fmt)
    depth = batch["depth"].to(device, non_blocking=nb).contiguous(memory_format=fmt)
    target = batch["target"].to(device, non_blocking=nb)
    return rgb, depth, target


# --------------------------------------------------------------------------- the loop


def train_step(net: nn.Module, optimizer: torch.optim.Optimizer, rgb: Tensor, depth: Tensor, target: Tensor, *,
               loss: str = "smooth_l1", precision: str = "fp32") -> dict[str, Tensor]:
    """One optimiser step on a batch; returns the loss terms (``compute_loss``'s dict).

    The network runs under the autocast of ``precision`` (resolved,
    :mod:`qfaap.runtime.precision`); the loss is computed in fp32 on its fp32 maps and
    the weights and the optimiser stay fp32, so bf16 needs no loss scaling.
    """
    from ..models.base import compute_loss
    from ..runtime.precision import network

    losses = compute_loss(network(net, rgb, depth, precision=precision), target, loss)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    optimizer.step()
    return losses


@dataclass
class TrainState:
    """Where a run is: completed epochs, steps done in the current epoch, optimiser steps in all."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    best_o_acc: float = -1.0
    best_epoch: int = -1
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: running loss sums (total, then each term) and step count of the current epoch, so a resumed
    #: epoch reports the loss of all its steps
    epoch_sums: list[float] = dataclasses.field(default_factory=list)
    epoch_steps: int = 0


def default_run_dir(cfg: TrainConfig) -> Path:
    return Path("runs") / "train" / f"{cfg.model}_{cfg.dataset}-{time.strftime('%Y%m%d-%H%M%S')}"


def _build_data(cfg: TrainConfig, input_size: int, ctx: DistContext, device: torch.device):
    """Training set (the main dataset's split and the mix sources'), held-out set, sampler and loaders."""
    from ..data import build_dataset, collate_grasp_batch

    common = dict(modality=cfg.modality, input_size=input_size, split_mode=cfg.split_mode,
                  split_ratio=cfg.split_ratio, seed=cfg.split_seed, rotation=cfg.rotation)
    train_ds, parts = build_train_set(cfg, augment=resolved_augment(cfg), **common)
    # the held-out split of the main dataset alone: what O-ACC and best.pt are about
    val_ds = build_dataset(cfg.dataset, cfg.root, split="val", augment=False, **common)
    steps = cfg.batches_per_epoch or max(1, len(train_ds) // (cfg.batch_size * ctx.world_size))
    sampler = ResumableDistributedSampler(len(train_ds), cfg.batch_size, steps, seed=cfg.seed,
                                          rank=ctx.rank, world_size=ctx.world_size)
    workers = dict(num_workers=cfg.num_workers, persistent_workers=cfg.num_workers > 0,
                   pin_memory=device.type == "cuda", collate_fn=collate_grasp_batch)
    train_loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, drop_last=False,
                              generator=torch.Generator().manual_seed(cfg.seed + 7919 * ctx.rank), **workers)
    n_val = len(val_ds) if cfg.max_eval_samples is None else min(len(val_ds), cfg.max_eval_samples)
    val_part = Subset(val_ds, list(range(ctx.rank, n_val, ctx.world_size)))  # each rank scores its share
    val_loader = DataLoader(val_part, batch_size=cfg.eval_batch_size or cfg.batch_size, shuffle=False, **workers)
    return train_ds, val_ds, sampler, train_loader, val_loader, parts


def _checkpoint_extra(cfg: TrainConfig, state: TrainState, optimizer: torch.optim.Optimizer,
                      steps_per_epoch: int, world_size: int) -> dict[str, Any]:
    return {
        "train_config": dataclasses.asdict(cfg),
        "optimizer": optimizer.state_dict(),
        "trainer": {**dataclasses.asdict(state), "steps_per_epoch": steps_per_epoch, "world_size": world_size},
        "rng": rng_state(),
    }


def _load_init(model, cfg: TrainConfig, input_size: int, device: torch.device) -> None:
    """Copy the weights of ``cfg.init`` into ``model``; a checkpoint of another shape is a one-line error.

    An rgb checkpoint may start an rgbd model: its RGB filters are copied and the new depth filters start at
    zero, so the first step computes what the rgb model did and training decides what depth adds.
    """
    from ..models.checkpoint import read_checkpoint, widened_to_depth

    data = read_checkpoint(cfg.init, map_location=device)
    have = (data.get("model_name"), data.get("modality"), data.get("input_size"))
    widened = have == (cfg.model, "rgb", input_size) and cfg.modality == "rgbd"
    if have != (cfg.model, cfg.modality, input_size) and not widened:
        raise ConfigError(f"--init {cfg.init} holds {have[0]} ({have[1]}, {have[2]} px), but the config trains "
                          f"{cfg.model} ({cfg.modality}, {input_size} px)")
    kind = data.get("depth_kind", "distance")
    if have[1] != "rgb" and kind != cfg.depth_kind:
        raise ConfigError(f"--init {cfg.init} reads depth_kind {kind!r}, but the config trains {cfg.depth_kind!r}")
    state = widened_to_depth(data["state_dict"], model.state_dict()) if widened else data["state_dict"]
    try:
        model.load_state_dict(state)
    except RuntimeError:
        raise ConfigError(f"--init {cfg.init}: its weights do not fit this {cfg.model} (another channel_size?)"
                          ) from None


@dataclass
class TrainRun:
    """A training run in progress: what its steps share (settings, model, optimiser, data, state, run folder)."""

    cfg: TrainConfig               # the settings, with the precision that runs in place of "auto"
    ctx: DistContext
    device: torch.device
    run_dir: Path
    model: nn.Module
    net: nn.Module                 # the model, wrapped in DistributedDataParallel under torchrun
    optimizer: torch.optim.Optimizer
    sampler: ResumableDistributedSampler
    train_loader: DataLoader
    val_loader: DataLoader
    n_train: int                   # training images per pass (the mix sources' and their repeats included)
    n_val: int                     # held-out images (before max_eval_samples)
    use_cl: bool                   # channels_last inputs and weights
    state: TrainState
    say: Callable[[str], None]     # the log (silent on ranks other than 0)
    sources: list[SourcePart] = dataclasses.field(default_factory=list)  # the main dataset first, then cfg.mix

    @property
    def last_path(self) -> Path:
        return self.run_dir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.run_dir / "best.pt"

    @property
    def steps_per_epoch(self) -> int:
        return self.sampler.steps


def setup_training(cfg: TrainConfig, *, resume: bool = False, log: Callable[[str], None] | None = None) -> TrainRun:
    """Step 1 of :func:`train`: check ``cfg``, build the model, data and optimiser, restore ``last.pt`` when
    resuming, and prepare the run folder (``config.yaml``, ``metrics.csv`` cut back to ``last.pt``)."""
    from ..models import create_model
    from ..runtime.compile import compile_network
    from ..runtime.precision import resolve_precision

    validate_config(cfg)
    ctx, device = setup_distributed(cfg.device)
    # the run folder and the checkpoints record the precision that ran, not "auto"
    cfg = dataclasses.replace(cfg, precision=resolve_precision(cfg.precision, device))
    say = (log or (lambda msg: None)) if ctx.is_main else (lambda msg: None)

    if resume and cfg.out is None:
        raise ConfigError("--resume needs the run folder: pass --out RUN_DIR (the folder holding last.pt)")
    run_dir = Path(cfg.out) if cfg.out is not None else broadcast_object(default_run_dir(cfg), ctx)
    if resume and not (run_dir / "last.pt").is_file():
        raise CheckpointError(f"cannot resume: {run_dir / 'last.pt'} does not exist")
    if not resume and (run_dir / "last.pt").exists():
        raise ConfigError(f"{run_dir} already holds a run (last.pt); pass --resume to continue it or choose "
                          "another --out")

    seed_everything(cfg.seed)  # the same initial weights on every rank
    model = create_model(cfg.model, modality=cfg.modality, input_size=cfg.input_size,
                         channel_size=cfg.channel_size, dropout=cfg.dropout, depth_kind=cfg.depth_kind)
    input_size = model.input_size  # the model refuses sizes its arithmetic cannot return
    train_ds, val_ds, sampler, train_loader, val_loader, parts = _build_data(cfg, input_size, ctx, device)

    model.to(device)
    use_cl = cfg.channels_last and model.size_multiple != 32  # TF-Grasp works on tokens
    if use_cl:
        model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    run = TrainRun(cfg=cfg, ctx=ctx, device=device, run_dir=run_dir, model=model, net=model, optimizer=optimizer,
                   sampler=sampler, train_loader=train_loader, val_loader=val_loader, n_train=len(train_ds),
                   n_val=len(val_ds), use_cl=use_cl, state=TrainState(), say=say, sources=parts)

    if resume:
        _restore(run)
    else:
        if cfg.init:
            _load_init(model, cfg, input_size, device)
            say(f"fine-tuning from {cfg.init}")
        if ctx.enabled:
            torch.manual_seed(cfg.seed + 10_007 * ctx.rank)  # distinct dropout/augmentation streams per rank

    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        for stale in run_dir.glob(".*.tmp"):  # left by a save that a kill interrupted; never a finished file
            stale.unlink(missing_ok=True)
        atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))
        if run.state.history or resume:
            write_csv(run_dir / "metrics.csv", run.state.history)  # drop rows newer than last.pt
    barrier(ctx)

    if ctx.enabled:
        run.net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    # the training forward compiled (the DDP wrapper included, as torch recommends, so its buckets split the
    # graph); the optimiser and the held-out pass (run.model) stay eager, and checkpoints save run.model's weights
    run.net = compile_network(run.net, cfg.compile)
    return run


def _restore(run: TrainRun) -> None:
    """Continue from ``last.pt``: model, optimiser, RNG, epoch and position inside the epoch, the best O-ACC."""
    from ..models.checkpoint import read_checkpoint

    cfg, ctx, last_path = run.cfg, run.ctx, run.last_path
    data = read_checkpoint(last_path, map_location=run.device)
    trainer = data.get("trainer")
    if not isinstance(trainer, dict) or "optimizer" not in data:
        raise CheckpointError(f"{last_path} is not a training checkpoint (no trainer/optimizer state)")
    if data["model_name"] != cfg.model or data["modality"] != cfg.modality:
        raise ConfigError(f"{last_path} trained {data['model_name']} ({data['modality']}), "
                          f"but the config asks for {cfg.model} ({cfg.modality})")
    if data.get("depth_kind", "distance") != cfg.depth_kind:
        raise ConfigError(f"{last_path} trained on depth_kind {data.get('depth_kind', 'distance')!r}, the config "
                          f"asks for {cfg.depth_kind!r}")
    if data["input_size"] != run.model.input_size:
        raise ConfigError(f"{last_path} trained at {data['input_size']} px, the config asks for "
                          f"{run.model.input_size} px")
    if trainer.get("world_size", 1) != ctx.world_size:
        raise ConfigError(f"{last_path} was trained by {trainer.get('world_size', 1)} process(es), this run has "
                          f"{ctx.world_size}: resume with the same number of processes")
    _check_same_mix(cfg, data.get("train_config") or {}, last_path)
    if trainer.get("steps_per_epoch") != run.steps_per_epoch:
        raise ConfigError(f"{last_path} has {trainer.get('steps_per_epoch')} steps per epoch, this config "
                          f"{run.steps_per_epoch}: resume with the same dataset, batch size and world size")
    run.model.load_state_dict(data["state_dict"])
    run.optimizer.load_state_dict(data["optimizer"])
    for group in run.optimizer.param_groups:  # the config decides the hyper-parameters, not the old run
        group["weight_decay"] = cfg.weight_decay
    state = run.state = TrainState(**{f.name: trainer[f.name] for f in dataclasses.fields(TrainState)})
    if ctx.is_main:
        set_rng_state(data["rng"])
    else:
        seed_everything(cfg.seed + 10_007 * ctx.rank + state.global_step)
    if run.best_path.is_file():  # best.pt may be newer than last.pt if a kill fell between the two writes
        best = read_checkpoint(run.best_path).get("metrics", {})
        if best.get("o_acc", -1.0) > state.best_o_acc:
            state.best_o_acc, state.best_epoch = float(best["o_acc"]), int(best.get("epoch", -1))
    run.say(f"resuming {run.run_dir} at epoch {state.epoch + 1}, step {state.step_in_epoch}/{run.steps_per_epoch} "
            f"({state.global_step} optimiser steps done)")


def _check_same_mix(cfg: TrainConfig, old_cfg: dict[str, Any], last_path: Path) -> None:
    """A resumed run trains on the sources it started with: another ``mix`` is refused (spelling aside)."""
    old = list(old_cfg.get("mix") or [])  # a checkpoint from before mixing existed: no mix
    if [parse_mix_spec(s).key() for s in old] != [s.key() for s in mix_sources(cfg)]:
        raise ConfigError(f"{last_path} was trained with mix {' '.join(old) or '(none)'}, the config asks for "
                          f"{' '.join(cfg.mix) or '(none)'}: resume with the same --mix")


def save_last(run: TrainRun) -> None:
    """Write ``last.pt`` (rank 0): the weights with the optimiser, RNG and trainer state that resume needs."""
    from ..models import save_checkpoint

    if run.ctx.is_main:
        state = run.state
        save_checkpoint(run.last_path, run.model, metrics=state.history[-1] if state.history else {},
                        **_checkpoint_extra(run.cfg, state, run.optimizer, run.steps_per_epoch, run.ctx.world_size))


def train_epoch(run: TrainRun) -> list[float]:
    """Step 2 of :func:`train`: the optimiser steps of the current epoch, from where it stands (mid-epoch
    after a resume), writing ``last.pt`` every ``checkpoint_every`` steps.

    Returns the epoch's loss sums (total, then each term of ``LOSS_TERMS``) and
    its step count, summed over the ranks: ``[total, *terms, steps]``.
    """
    from tqdm.auto import tqdm

    from ..models.base import LOSS_TERMS

    cfg, ctx, state, device = run.cfg, run.ctx, run.state, run.device
    epoch = state.epoch
    # set per epoch from the config, not stepped: a resumed run (even one resumed with new milestones) gets
    # the rate its epoch number says
    for group in run.optimizer.param_groups:
        group["lr"] = epoch_lr(cfg, epoch)
    run.sampler.set_epoch(epoch, state.step_in_epoch)
    run.net.train()
    sums = torch.zeros(len(LOSS_TERMS) + 1, dtype=torch.float64, device=device)
    n_steps = 0
    if state.epoch_steps and ctx.is_main:  # resumed mid-epoch: the steps before the kill count too
        sums += torch.tensor(state.epoch_sums, dtype=torch.float64, device=device)
        n_steps = state.epoch_steps
    bar = tqdm(total=run.steps_per_epoch, initial=state.step_in_epoch, desc=f"epoch {epoch + 1}/{cfg.epochs}",
               # None: tqdm turns itself off when stderr is not a terminal (logs stay readable)
               disable=True if not (ctx.is_main and cfg.progress) else None, dynamic_ncols=True, leave=False)
    for batch in run.train_loader:
        rgb, depth, target = _to_device(batch, device, run.use_cl)
        losses = train_step(run.net, run.optimizer, rgb, depth, target, loss=cfg.loss, precision=cfg.precision)
        sums += torch.stack([losses["loss"].detach()] + [losses[k].detach() for k in LOSS_TERMS]).double()
        n_steps += 1
        state.step_in_epoch += 1
        state.global_step += 1
        bar.update(1)
        if ctx.is_main and cfg.progress and n_steps % 10 == 0:
            bar.set_postfix(loss=f"{float(sums[0]) / n_steps:.4f}")
        if cfg.checkpoint_every and state.global_step % cfg.checkpoint_every == 0:
            state.epoch_sums, state.epoch_steps = sums.tolist(), n_steps
            save_last(run)
    bar.close()
    return all_reduce_values(sums.tolist() + [float(n_steps)], ctx, device)


def evaluate_epoch(run: TrainRun, totals: list[float], t0: float) -> dict[str, Any]:
    """Step 3 of :func:`train`: score the held-out split after an epoch and close the epoch in the state.

    ``totals`` is :func:`train_epoch`'s return, ``t0`` when the epoch started.
    Returns the epoch's ``metrics.csv`` row (appended to ``run.state.history``).
    """
    from ..models.base import LOSS_TERMS

    state = run.state
    epoch = state.epoch
    denom = max(totals[-1], 1.0)
    scores = evaluate(run.model, run.val_loader, run.device, loss=run.cfg.loss, ctx=run.ctx,
                      channels_last=run.use_cl, precision=run.cfg.precision)
    row = {"epoch": epoch + 1, "step": state.global_step, "train_loss": totals[0] / denom,
           **{f"train_{k}": totals[1 + i] / denom for i, k in enumerate(LOSS_TERMS)},
           **scores, "lr": run.optimizer.param_groups[0]["lr"], "seconds": round(time.perf_counter() - t0, 2)}
    state.epoch, state.step_in_epoch = epoch + 1, 0
    state.epoch_sums, state.epoch_steps = [], 0
    state.history.append(row)
    return row


def save_epoch(run: TrainRun, row: dict[str, Any]) -> bool:
    """Step 4 of :func:`train`: ``best.pt`` when the epoch's O-ACC is the best so far, then ``last.pt`` and
    ``metrics.csv`` (rank 0 writes). Returns whether the epoch was the best."""
    from ..models import save_checkpoint

    state, ctx = run.state, run.ctx
    improved = row["o_acc"] > state.best_o_acc
    if improved:
        state.best_o_acc, state.best_epoch = row["o_acc"], row["epoch"]
        if ctx.is_main:
            save_checkpoint(run.best_path, run.model, metrics=row,
                            **_checkpoint_extra(run.cfg, state, run.optimizer, run.steps_per_epoch, ctx.world_size))
    save_last(run)
    if ctx.is_main:
        write_csv(run.run_dir / "metrics.csv", state.history)
    return improved


def train(cfg: TrainConfig, *, resume: bool = False, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train ``cfg.model`` on ``cfg.dataset``; returns a summary (run folder, steps, metrics).

    With ``resume=True`` the run continues from ``<out>/last.pt``: model,
    optimiser, RNG, epoch and position inside the epoch. Without it, a run
    folder that already holds a ``last.pt`` is refused (so a finished run is
    never overwritten by accident). The steps, in order: :func:`setup_training`,
    then per epoch :func:`train_epoch`, :func:`evaluate_epoch` and :func:`save_epoch`.
    """
    from ..runtime.precision import describe

    run = setup_training(cfg, resume=resume, log=log)
    cfg, ctx = run.cfg, run.ctx
    data = f"{cfg.dataset} + mix" if cfg.mix else cfg.dataset
    run.say(f"training {cfg.model} ({run.model.inputs}) on {data}: {run.n_train} "
            f"train / {run.n_val} held-out images, {run.steps_per_epoch} steps × {cfg.epochs} epochs, "
            f"batch {cfg.batch_size}×{ctx.world_size}, {run.device}, {describe(cfg.precision)}"
            f"{', torch.compile (the first steps compile)' if cfg.compile else ''}; "
            f"run folder {run.run_dir}")
    if cfg.mix:
        run.say(describe_parts(run.sources))
    while run.state.epoch < cfg.epochs:
        t0 = time.perf_counter()
        totals = train_epoch(run)
        # epoch end: the reduced training loss, the held-out scores, then best, last and metrics
        row = evaluate_epoch(run, totals, t0)
        save_epoch(run, row)
        run.say(f"epoch {row['epoch']}/{cfg.epochs}: train loss {row['train_loss']:.4f}, val loss "
                f"{row['val_loss']:.4f}, O-ACC {row['o_acc']:.3f} ({row['val_images']} images), "
                f"{row['seconds']:.1f} s")
        barrier(ctx)

    state = run.state
    return {"rank": ctx.rank, "run_dir": str(run.run_dir), "global_step": state.global_step, "epochs": state.epoch,
            "best_o_acc": state.best_o_acc, "best_epoch": state.best_epoch, "precision": cfg.precision,
            "last": state.history[-1] if state.history else {}}


