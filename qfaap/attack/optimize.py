"""Optimising an Adversarial Quality Patch against a frozen model (SPEC §3, §13): :func:`optimize_aqp`.

Adam (AMSGrad) at lr 0.03, ×0.1 at epochs 30 and 40, 50 epochs of batch 8,
the patch pasted at a random scale (0.1–1 of its side) and position per
sample, the paper's loss (or the reference code's). After every epoch the
patch is scored on the held-out split (no augmentation, a fixed seeded table
of placements) for AQP and AQP&PQGD Q-ACC, and the best one is kept. The
network runs at ``precision`` (``auto``: bf16 autocast where the hardware has
it); the loss, the patch and its optimiser are fp32. Under ``torchrun`` each
process takes its share of the batches and the patch gradients are averaged.

With ``save=True`` (what ``qfaap optimize-aqp`` does) the run writes a folder:
``config.yaml``, ``metrics.csv``, ``patches/epoch_NNN.{png,pt}``,
``aqp_best.{png,pt}``, ``aqp_last.{png,pt}``, ``state.pt`` (``resume``) and
``qacc_per_epoch.png`` (Fig. 4). With ``save=False`` nothing is written; the
returned :class:`AQPResult` holds the patches and the per-epoch metrics
either way::

    from qfaap.aqp import optimize_aqp
    result = optimize_aqp(checkpoint="runs/train/gr/best.pt", epochs=5, save=False, progress=print)
    result.patch, result.epochs[-1]["q_acc"]
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from torch import Tensor

from ..config import build_config, config_to_yaml
from ..errors import ConfigError
from .config import BEST_METRICS, LOWER_IS_BETTER, AQPConfig, validate_aqp_config

Log = Callable[[str], None]


@dataclass
class AQPResult:
    """What :func:`optimize_aqp` returns."""

    #: the best patch by ``config.best_metric`` (3×S×S in [0, 1], CPU); the last one when no epoch scored
    patch: Tensor
    #: the patch after the last epoch
    last_patch: Tensor
    #: 1-based epoch of :attr:`patch` (-1: no epoch gave a finite score)
    best_epoch: int
    #: the value of ``config.best_metric`` at :attr:`best_epoch` (nan: none)
    best_value: float
    #: one row per finished epoch, as in ``metrics.csv`` (loss terms, Q-ACC, ring max Q, seconds, ...)
    epochs: list[dict[str, Any]]
    #: the run folder (None with ``save=False``)
    run_dir: Path | None
    #: the settings that ran: the checkpoint, split and precision resolved
    config: AQPConfig = field(repr=False)


def _epoch_seed(cfg: AQPConfig, epoch: int, rank: int) -> int:
    # One seed per (epoch, rank): a resumed run replays exactly what the uninterrupted one would do.
    return (cfg.seed * 1_000_003 + epoch * 1009 + rank) % (2**63 - 1)


def _number(value: Any) -> Any:
    """A ``metrics.csv`` cell read back as the number it was written from (rows of a resumed run)."""
    if not isinstance(value, str):
        return value
    try:
        f = float(value)
    except ValueError:
        return value
    return int(f) if f.is_integer() and value.lstrip("-").isdigit() else f


@dataclass
class _PatchState:
    """The patch, its optimiser and schedule, and the best score so far (signed: higher is better)."""

    patch: Tensor
    opt: torch.optim.Optimizer
    sched: Any
    start_epoch: int = 0
    best: float = -math.inf
    best_epoch: int = -1
    best_patch: Tensor | None = None


# ----------------------------------------------------------------------------- the steps of a run


def _resolve(cfg: AQPConfig | None, overrides: dict[str, Any]) -> AQPConfig:
    """A private copy of ``cfg`` (default :class:`AQPConfig`) with ``overrides`` applied and checked."""
    base = dataclasses.asdict(cfg if cfg is not None else AQPConfig())
    # build_config rejects an unknown key (listing the valid ones) and checks every value's type
    return build_config(AQPConfig, {**base, **overrides}, source="optimize_aqp")


def _run_folder(cfg: AQPConfig, model, ctx, save: bool) -> Path | None:
    """The run folder, made by rank 0 and broadcast to the others (None without ``save``)."""
    from ..runs import make_run_dir

    if not save:
        return None
    run_dir = Path(cfg.out) if cfg.out else None
    if ctx.is_main:
        run_dir = make_run_dir(cfg.out, "aqp", f"{model.model_name}-{cfg.dataset}")
    if ctx.enabled:
        import torch.distributed as dist

        box = [str(run_dir)]
        dist.broadcast_object_list(box, src=0)
        run_dir = Path(box[0])
    return run_dir


def _start(cfg: AQPConfig, side: int, device: torch.device, run_dir: Path | None, log, ctx) -> _PatchState:
    """A fresh seeded patch and its optimiser, or, with ``cfg.resume``, the state of the last finished epoch."""
    from .patch import init_patch, load_patch

    g0 = torch.Generator(device=device).manual_seed(_epoch_seed(cfg, -1, 0))
    patch = init_patch(side, generator=g0, device=device)
    patch.requires_grad_(True)
    opt = torch.optim.Adam([patch], lr=cfg.lr, amsgrad=True)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(cfg.lr_milestones), gamma=cfg.lr_gamma)
    st = _PatchState(patch, opt, sched)
    if run_dir is None:
        return st
    state_path = run_dir / "state.pt"
    if not cfg.resume:
        if log is not None and log.rows:
            raise ConfigError(f"{run_dir} already holds a run (metrics.csv); use --resume or another --out")
        return st
    if not state_path.is_file():
        raise ConfigError(f"--resume: no state.pt in {run_dir} (nothing to continue)")
    state = torch.load(state_path, map_location=device, weights_only=True)
    if tuple(state["patch"].shape) != tuple(patch.shape):
        raise ConfigError(f"--resume: {state_path} holds a {tuple(state['patch'].shape)} patch, "
                          f"this config makes {tuple(patch.shape)}")
    with torch.no_grad():
        patch.copy_(state["patch"].to(device))
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    if state.get("best_metric", "q_acc") != cfg.best_metric:
        raise ConfigError(f"--resume: {state_path} picked aqp_best by {state.get('best_metric', 'q_acc')}, "
                          f"this config by {cfg.best_metric}; resume with the same best_metric")
    st.start_epoch, st.best, st.best_epoch = int(state["epoch"]), float(state["best"]), int(state["best_epoch"])
    best_file = run_dir / "aqp_best.pt"
    if st.best_epoch > 0 and best_file.is_file():
        st.best_patch = load_patch(best_file).cpu()
    if ctx.is_main:
        log.truncate(st.start_epoch)
    return st


def _train_epoch(cfg: AQPConfig, st: _PatchState, model, train_ds, epoch: int, device: torch.device, ctx
                 ) -> tuple[list[float], int, float]:
    """One epoch of patch updates; returns (mean loss terms over all ranks, steps, lr of the epoch)."""
    from tqdm import tqdm

    from ..data import collate_grasp_batch
    from ..runtime.distributed import all_reduce_sum
    from ..runtime.precision import network
    from . import loss as loss_mod
    from .masks import draw_placements, place_patch
    from .scoring import to_device

    seed = _epoch_seed(cfg, epoch, ctx.rank)
    torch.manual_seed(seed)  # the dataset's augmentation draws from torch's RNG
    gp = torch.Generator(device=device).manual_seed(seed)
    gs = torch.Generator().manual_seed(_epoch_seed(cfg, epoch, 0))
    if ctx.enabled:
        # one permutation for all ranks (same seed), split by rank; set_epoch varies it
        sampler = torch.utils.data.DistributedSampler(train_ds, num_replicas=ctx.world_size,
                                                      rank=ctx.rank, shuffle=True, seed=cfg.seed)
        sampler.set_epoch(epoch)
    else:
        sampler = torch.utils.data.RandomSampler(train_ds, generator=gs)
    loader = torch.utils.data.DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler,
                                         num_workers=cfg.num_workers, collate_fn=collate_grasp_batch,
                                         drop_last=False)
    steps = len(loader) if cfg.batches_per_epoch is None else min(len(loader), cfg.batches_per_epoch)
    loss_kw = dict(variant=cfg.variant, quality_norm=cfg.quality_norm, alpha=cfg.alpha, beta=cfg.beta,
                   gamma=cfg.gamma, ring_weight=cfg.ring_weight, ring_px=cfg.ring_px)
    patch = st.patch
    sums = torch.zeros(5, device=device, dtype=torch.float64)
    bar = tqdm(total=steps, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False,
               disable=None if ctx.is_main else True, dynamic_ncols=True)
    for step, batch in enumerate(loader):
        if step >= steps:
            break
        rgb, depth = to_device(batch, device, cfg.channels_last)
        rects = [r.to(device) for r in batch["rects"]]
        rows = draw_placements(cfg.placement, rgb.shape[0], generator=gp,
                               scale_range=(cfg.scale_min, cfg.scale_max), device=device)
        patched, mask = place_patch(rgb, patch, rows, rects)
        # the network under autocast, the loss on its fp32 quality map
        quality = network(model, patched, depth, precision=cfg.precision).quality
        terms = loss_mod.aqp_loss(quality, mask, patch, **loss_kw)
        st.opt.zero_grad(set_to_none=True)
        terms.total.backward()
        if ctx.enabled:
            all_reduce_sum(patch.grad, ctx).div_(ctx.world_size)
        st.opt.step()
        with torch.no_grad():
            patch.clamp_(0.0, 1.0)
            sums += torch.stack([t.detach().double() for t in
                                 (terms.total, terms.quality, terms.tv, terms.diff, terms.ring)])
        bar.update(1)
        if step % 10 == 0:
            bar.set_postfix(loss=f"{float(terms.total.detach()):.4f}")
    bar.close()
    n_steps = torch.tensor([float(steps)], device=device, dtype=torch.float64)
    all_reduce_sum(sums, ctx)
    all_reduce_sum(n_steps, ctx)
    lr_now = st.opt.param_groups[0]["lr"]
    st.sched.step()
    return (sums / n_steps.clamp(min=1)).tolist(), int(n_steps.item()), lr_now


def _validate(cfg: AQPConfig, patch: Tensor, model, val, device: torch.device, ctx) -> dict[str, dict]:
    """AQP (and AQP&PQGD) Q-ACC and ring max Q of ``patch`` on the fixed validation placements."""
    from .scoring import Method, score_methods

    loader, table = val
    methods = [Method("aqp", patch.detach(), 0)]
    if cfg.pqgd_iters:
        methods.append(Method("aqp_pqgd", patch.detach(), cfg.pqgd_iters))
    pqgd_kw = dict(step=cfg.pqgd_step, eps=cfg.pqgd_eps, quality_norm=cfg.quality_norm)
    res, _ = score_methods(model, loader, table, methods, device=device, channels_last=cfg.channels_last,
                           pqgd_kw=pqgd_kw, ring_px=cfg.ring_px, dist_ctx=ctx, precision=cfg.precision)
    return res


def _epoch_row(epoch: int, lr: float, steps: int, means: list[float], res: dict, n_val: int,
               train_s: float, t_epoch: float) -> dict[str, Any]:
    """The ``metrics.csv`` row of a finished epoch (1-based ``epoch``; seconds since ``t_epoch``)."""
    nan = float("nan")
    return {
        "epoch": epoch + 1, "lr": lr, "steps": steps,
        "loss": means[0], "loss_quality": means[1], "loss_tv": means[2], "loss_diff": means[3],
        "loss_ring": means[4],
        "q_acc": res["aqp"]["q_acc"], "q_acc_raw": res["aqp"]["q_acc_raw"],
        "q_acc_pqgd": res.get("aqp_pqgd", {}).get("q_acc", nan),
        "q_acc_pqgd_raw": res.get("aqp_pqgd", {}).get("q_acc_raw", nan),
        "ring_max_q": res["aqp"]["ring_max_q"],
        "val_images": n_val, "train_seconds": round(train_s, 3),
        "epoch_seconds": round(time.perf_counter() - t_epoch, 3),
    }


def _save_epoch(run_dir: Path, cfg: AQPConfig, st: _PatchState, row: dict, improved: bool, meta: dict,
                log) -> None:
    """The epoch's patch, aqp_last (and aqp_best), its metrics row, state.pt and the Fig. 4 plot."""
    from ..fileio import atomic_torch_save
    from .patch import save_patch

    epoch = row["epoch"]
    p = st.patch.detach()
    save_patch(run_dir / "patches" / f"epoch_{epoch:03d}", p, epoch=epoch,
               metrics={k: row[k] for k in BEST_METRICS}, **meta)
    save_patch(run_dir / "aqp_last", p, epoch=epoch, **meta)
    if improved:
        save_patch(run_dir / "aqp_best", p, epoch=epoch, metrics={k: row[k] for k in BEST_METRICS}, **meta)
    log.append(row)
    # the state is written last: a kill before it replays this epoch on resume
    atomic_torch_save({"patch": p.cpu(), "optimizer": st.opt.state_dict(), "scheduler": st.sched.state_dict(),
                       "epoch": epoch, "best": st.best, "best_epoch": st.best_epoch,
                       "best_metric": cfg.best_metric}, run_dir / "state.pt")
    _plot_epochs(run_dir, log.rows)


def _plot_epochs(run_dir: Path, rows: list[dict]) -> None:
    """Fig. 4: ``qacc_per_epoch.png`` from the rows so far."""
    from ..fileio import atomic_imwrite
    from ..plots import qacc_epochs_plot

    atomic_imwrite(run_dir / "qacc_per_epoch.png", qacc_epochs_plot(rows), rgb=True)


def _epoch_line(cfg: AQPConfig, row: dict) -> str:
    """The line printed after an epoch: loss, Q-ACC (and with PQGD), raw Q-ACC, seconds."""
    pq = (f"Q-ACC&PQGD {100 * row['q_acc_pqgd']:.1f}%  " if cfg.pqgd_iters else "")
    pq_raw = f" / {100 * row['q_acc_pqgd_raw']:.1f}%" if cfg.pqgd_iters else ""
    return (f"epoch {row['epoch']}/{cfg.epochs}  loss {row['loss']:.4f}  Q-ACC {100 * row['q_acc']:.1f}%  {pq}"
            f"raw {100 * row['q_acc_raw']:.1f}%{pq_raw}  ({row['epoch_seconds']:.1f} s)")


# ----------------------------------------------------------------------------- the optimiser


@dataclass
class _Run:
    """What :func:`_setup` prepares for the epoch loop: the model, the splits, the folder and the patch state."""

    model: Any
    train_ds: Any
    #: the validation loader and its fixed placement table
    val: tuple[Any, Any]
    n_val: int
    run_dir: Path | None
    #: the run folder's metrics.csv (None with ``save=False``)
    log: Any
    st: _PatchState
    #: what every saved patch file records about the run
    meta: dict[str, Any]


def _check(cfg: AQPConfig, save: bool) -> None:
    """Refuse settings that cannot run (``save=False`` with a folder to write) and apply ``cfg.threads``."""
    if not save and (cfg.resume or cfg.out):
        raise ConfigError("optimize_aqp(save=False) writes no run folder: it takes neither out nor resume")
    validate_aqp_config(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)


def _signed(cfg: AQPConfig, value: float) -> float:
    """``value`` of ``cfg.best_metric`` as a score where higher is better (and back: the map is its own inverse)."""
    return -value if cfg.best_metric in LOWER_IS_BETTER else value


def _patch_meta(cfg: AQPConfig, model) -> dict[str, Any]:
    """What each saved patch file records about the run."""
    return dict(model=model.model_name, modality=model.modality, input_size=model.input_size,
                checkpoint=str(cfg.checkpoint), dataset=cfg.dataset, variant=cfg.variant,
                placement=cfg.placement, quality_norm=cfg.quality_norm, precision=cfg.precision)


def _validation_set(cfg: AQPConfig, val_ds, device: torch.device, ctx) -> tuple[tuple[Any, Any], int]:
    """The held-out loader (sharded over ranks) and its seeded placement table; returns ``((loader, table), n)``."""
    from .masks import draw_placements
    from .scoring import test_loader

    val_loader, n_val = test_loader(val_ds, limit=cfg.val_limit, batch_size=cfg.val_batch_size,
                                    num_workers=cfg.num_workers, dist_ctx=ctx)
    gv = torch.Generator(device=device).manual_seed(cfg.val_seed)
    val_table = draw_placements(cfg.placement, n_val, generator=gv, scale_range=(cfg.scale_min, cfg.scale_max),
                                device=device)
    return (val_loader, val_table), n_val


def _setup(cfg: AQPConfig, save: bool, ctx, device: torch.device, say: Log) -> _Run:
    """Resolve the model and precision, build the splits, the run folder and the patch state; announce the run."""
    from ..runs import MetricsLog
    from ..runtime.precision import describe, resolve_precision
    from ..shipped.registry import resolve_model_files
    from .scoring import build_split, load_attack_model, resolve_split

    cfg.checkpoint, _ = resolve_model_files(cfg.checkpoint, None, needs_patch=False, log=say)
    # config.yaml and the patch files record the precision that ran, not "auto"
    cfg.precision = resolve_precision(cfg.precision, device)
    model, info = load_attack_model(cfg.checkpoint, device, channels_last=cfg.channels_last, compile=cfg.compile)
    resolve_split(cfg, info)
    train_ds = build_split(cfg, model, "train", augment=cfg.augment)
    val_ds = build_split(cfg, model, "val", augment=False)
    side = cfg.patch_size or model.input_size
    run_dir = _run_folder(cfg, model, ctx, save)
    log = MetricsLog(run_dir / "metrics.csv") if run_dir is not None else None
    st = _start(cfg, side, device, run_dir, log, ctx)
    if ctx.is_main and run_dir is not None:
        from ..fileio import atomic_write_text

        atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))
    val, n_val = _validation_set(cfg, val_ds, device, ctx)
    where = f"run folder {run_dir}" if run_dir is not None else "no run folder"
    say(f"optimising a {side}px AQP against {model.model_name} ({model.inputs}) "
        f"on {cfg.dataset}: epochs {st.start_epoch + 1}-{cfg.epochs}, {device}, {describe(cfg.precision)}"
        f"{', torch.compile' if cfg.compile else ''}; "
        f"{where}")
    return _Run(model=model, train_ds=train_ds, val=val, n_val=n_val, run_dir=run_dir, log=log, st=st,
                meta=_patch_meta(cfg, model))


def _one_epoch(cfg: AQPConfig, run: _Run, epoch: int, device: torch.device, ctx) -> tuple[dict[str, Any], bool]:
    """Train and score one epoch and keep the patch when it beats the best; returns (its metrics row, improved)."""
    st = run.st
    t_epoch = time.perf_counter()
    means, steps, lr_now = _train_epoch(cfg, st, run.model, run.train_ds, epoch, device, ctx)
    train_s = time.perf_counter() - t_epoch
    res = _validate(cfg, st.patch, run.model, run.val, device, ctx)
    row = _epoch_row(epoch, lr_now, steps, means, res, run.n_val, train_s, t_epoch)
    # ``best`` holds the signed score, so "higher is better" serves every metric
    score = _signed(cfg, row[cfg.best_metric])
    improved = not math.isnan(score) and score > st.best
    if improved:
        st.best, st.best_epoch = score, epoch + 1
        st.best_patch = st.patch.detach().cpu().clone()
    row["best_epoch"] = st.best_epoch
    return row, improved


def _epochs(cfg: AQPConfig, run: _Run, device: torch.device, ctx, say: Log,
            on_epoch: Callable[[dict[str, Any]], None] | None) -> list[dict[str, Any]]:
    """The epoch loop (from the resumed epoch on); returns every finished epoch's row, the resumed ones first."""
    from ..models.base import frozen

    rows: list[dict[str, Any]] = [] if run.log is None else [{k: _number(v) for k, v in r.items()}
                                                              for r in run.log.rows]
    with frozen(run.model, eval_mode=True):
        for epoch in range(run.st.start_epoch, cfg.epochs):
            row, improved = _one_epoch(cfg, run, epoch, device, ctx)
            rows.append(row)
            if ctx.is_main:
                if run.run_dir is not None:
                    _save_epoch(run.run_dir, cfg, run.st, row, improved, run.meta, run.log)
                say(_epoch_line(cfg, row))
                if on_epoch is not None:
                    on_epoch(dict(row))
    return rows


def _best_line(cfg: AQPConfig, run: _Run) -> str:
    """The closing line: the best value of ``cfg.best_metric``, its epoch and (with a folder) aqp_best.png."""
    shown = f"{-run.st.best:.3f}" if cfg.best_metric in LOWER_IS_BETTER else f"{100 * run.st.best:.1f}%"
    return (f"best {cfg.best_metric} {shown} at epoch {run.st.best_epoch}"
            + (f": {run.run_dir / 'aqp_best.png'}" if run.run_dir is not None else ""))


def _result(cfg: AQPConfig, run: _Run, rows: list[dict[str, Any]]) -> AQPResult:
    """The :class:`AQPResult` of a finished run: the best patch (else the last), its value, the rows."""
    st = run.st
    last = st.patch.detach().cpu().clone()
    best_value = _signed(cfg, st.best) if st.best_epoch > 0 else float("nan")
    return AQPResult(patch=st.best_patch if st.best_patch is not None else last, last_patch=last,
                     best_epoch=st.best_epoch, best_value=best_value, epochs=rows, run_dir=run.run_dir, config=cfg)


def optimize_aqp(cfg: AQPConfig | None = None, *, save: bool = True, progress: Log | None = None,
                 on_epoch: Callable[[dict[str, Any]], None] | None = None, **overrides: Any) -> AQPResult:
    """Optimise an AQP as ``cfg`` (default :class:`AQPConfig`, then ``overrides``) says; returns an :class:`AQPResult`.

    ``save``: write the run folder (``cfg.out``, default ``runs/aqp/<model>-<dataset>-<time>``);
    ``False`` writes nothing (and cannot ``resume``). ``progress`` receives the lines the command
    prints (the settings, one line per epoch, the best epoch); ``on_epoch`` each epoch's metrics row
    as it finishes. Without ``checkpoint`` the shipped default model is attacked. Under torchrun
    only rank 0 calls them and writes files; every rank returns the result. ``cfg`` is not modified.
    """
    from ..runtime.distributed import barrier, cleanup_distributed, setup_distributed

    cfg = _resolve(cfg, overrides)
    _check(cfg, save)
    ctx, device = setup_distributed(cfg.device)
    say: Log = (progress or (lambda s: None)) if ctx.is_main else (lambda s: None)
    try:
        run = _setup(cfg, save, ctx, device, say)
        rows = _epochs(cfg, run, device, ctx, say, on_epoch)
        say(_best_line(cfg, run))
        # every rank reaches the teardown together: a gloo rank whose peer has already left can abort at exit
        barrier(ctx)
    finally:
        cleanup_distributed()
    return _result(cfg, run, rows)
