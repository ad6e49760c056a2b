"""``qfaap optimize-aqp``: optimise an Adversarial Quality Patch against a frozen model (SPEC §3, §13).

Adam (AMSGrad) at lr 0.03, ×0.1 at epochs 30 and 40, 50 epochs of batch 8,
the patch pasted at a random scale (0.1–1 of its side) and position per
sample, the paper's loss (or the reference code's). After every epoch the
patch is scored on the held-out split (no augmentation, a fixed seeded table
of placements) for AQP and AQP&PQGD Q-ACC, written as a lossless 8-bit PNG
and as a tensor, and the best one is kept. ``--resume`` continues from the
last finished epoch; under ``torchrun`` each process takes its share of the
batches and the patch gradients are averaged. The network runs at
``--precision`` (``auto``: bf16 autocast where the hardware has it); the loss,
the patch and its optimiser are fp32.

Run folder: ``config.yaml``, ``metrics.csv``, ``patches/epoch_NNN.{png,pt}``,
``aqp_best.{png,pt}``, ``aqp_last.{png,pt}``, ``state.pt`` (resume),
``qacc_per_epoch.png`` (Fig. 4).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from ..config import add_config_args, config_from_args, config_to_yaml, load_config
from ..precision import PRECISION_HELP, check_precision

BEST_METRICS = ("q_acc", "q_acc_raw", "q_acc_pqgd", "q_acc_pqgd_raw", "ring_max_q")
#: metrics where a smaller value is better (the patch should leave its surroundings dull)
LOWER_IS_BETTER = ("ring_max_q",)


def _h(text: str) -> dict:
    return {"help": text}


@dataclass
class AQPConfig:
    checkpoint: str = field(default="", metadata=_h("trained model checkpoint (qfaap train-model)"))
    dataset: Optional[Literal["cornell", "jacquard", "ocid"]] = field(
        default=None, metadata=_h("dataset loader (default: the checkpoint's training dataset)"))
    root: Optional[str] = field(default=None, metadata=_h("dataset folder (default: the checkpoint's)"))
    out: Optional[str] = field(default=None, metadata=_h("run folder (default runs/aqp/<model>-<dataset>-<time>)"))
    epochs: int = field(default=50, metadata=_h("epochs"))
    batch_size: int = field(default=8, metadata=_h("images per step (per process under torchrun)"))
    batches_per_epoch: Optional[int] = field(default=None, metadata=_h("cap on steps per epoch (CPU budget)"))
    lr: float = field(default=0.03, metadata=_h("Adam (AMSGrad) learning rate"))
    lr_milestones: list[int] = field(default_factory=lambda: [30, 40], metadata=_h("epochs where lr ×= lr_gamma"))
    lr_gamma: float = field(default=0.1, metadata=_h("lr decay factor"))
    variant: Literal["paper", "reference"] = field(default="paper", metadata=_h("AQP loss variant"))
    quality_norm: Literal["minmax", "none"] = field(default="minmax", metadata=_h("quality normalisation"))
    alpha: float = field(default=0.1, metadata=_h("variance weight (paper variant)"))
    beta: float = field(default=0.1, metadata=_h("TV weight (paper variant)"))
    gamma: float = field(default=0.5, metadata=_h("difference-loss weight (paper variant)"))
    patch_size: Optional[int] = field(default=None, metadata=_h("patch side (default: the model's input size)"))
    scale_min: float = field(default=0.1, metadata=_h("smallest random patch scale"))
    scale_max: float = field(default=1.0, metadata=_h("largest random patch scale"))
    placement: Literal["square", "hand"] = field(
        default="square", metadata=_h("squares at random positions (paper) or hand silhouettes touching an object"))
    ring_weight: float = field(default=0.0, metadata=_h("λ of the neighbourhood term (0 = off)"))
    ring_px: int = field(default=8, metadata=_h("width r of the band around the mask, pixels"))
    pqgd_iters: int = field(default=1, metadata=_h("PQGD iterations for the AQP&PQGD validation"))
    pqgd_step: float = field(default=0.008, metadata=_h("PQGD step δ"))
    pqgd_eps: float = field(default=8 / 255, metadata=_h("PQGD projection radius ε"))
    augment: bool = field(default=True, metadata=_h("random zoom/rotation of training images"))
    val_limit: Optional[int] = field(default=None, metadata=_h("score only the first N held-out images"))
    val_batch_size: int = field(default=8, metadata=_h("batch size of the validation pass"))
    val_seed: int = field(default=0, metadata=_h("seed of the fixed validation placements"))
    best_metric: Literal[BEST_METRICS] = field(  # type: ignore[valid-type]
        default="q_acc", metadata=_h("validation metric that picks aqp_best; ring_max_q (lowest wins) is the "
                                     "mean best raw quality in the ring_px band around the patch, what a "
                                     "neighbourhood-term patch should lower"))
    split_mode: Optional[Literal["image", "object", "official"]] = field(
        default=None, metadata=_h("train/test split (default: the checkpoint's, else image)"))
    split_ratio: Optional[float] = field(
        default=None, metadata=_h("training fraction (default: the checkpoint's, else 0.9)"))
    split_seed: Optional[int] = field(
        default=None, metadata=_h("split shuffle seed (default: the checkpoint's, else 123)"))
    seed: int = field(default=0, metadata=_h("seed of the patch init, batch order and placements"))
    num_workers: int = field(default=0, metadata=_h("DataLoader workers"))
    device: str = field(default="auto", metadata=_h("auto, cpu, cuda or cuda:N"))
    channels_last: bool = field(default=True, metadata=_h("NHWC model and inputs on CPU"))
    precision: str = field(default="auto", metadata=_h(PRECISION_HELP))
    threads: Optional[int] = field(default=None, metadata=_h("torch intra-op threads (default: torch's)"))
    resume: bool = field(default=False, metadata=_h("continue the run in --out from its last epoch"))


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_args(p, AQPConfig)
    p.set_defaults(func=run)


def _validate(cfg: AQPConfig) -> None:
    from ..errors import ConfigError

    if cfg.epochs < 1 or cfg.batch_size < 1 or cfg.val_batch_size < 1:
        raise ConfigError("epochs, batch_size and val_batch_size must be >= 1")
    if cfg.batches_per_epoch is not None and cfg.batches_per_epoch < 1:
        raise ConfigError(f"batches_per_epoch must be >= 1, got {cfg.batches_per_epoch}")
    if not (0 < cfg.scale_min <= cfg.scale_max):
        raise ConfigError(f"need 0 < scale_min <= scale_max, got {cfg.scale_min}, {cfg.scale_max}")
    if cfg.lr <= 0:
        raise ConfigError(f"lr must be > 0, got {cfg.lr}")
    if cfg.ring_weight < 0 or cfg.ring_px < 1:
        raise ConfigError("ring_weight must be >= 0 and ring_px >= 1")
    if cfg.pqgd_iters < 0:
        raise ConfigError(f"pqgd_iters must be >= 0, got {cfg.pqgd_iters}")
    if cfg.pqgd_iters == 0 and "pqgd" in cfg.best_metric:
        raise ConfigError(f"best_metric {cfg.best_metric} needs pqgd_iters >= 1")
    if cfg.resume and not cfg.out:
        raise ConfigError("--resume needs --out RUN_FOLDER (the run to continue)")
    check_precision(cfg.precision)


def _epoch_seed(cfg: AQPConfig, epoch: int, rank: int) -> int:
    # One seed per (epoch, rank): a resumed run replays exactly what the uninterrupted one would do.
    return (cfg.seed * 1_000_003 + epoch * 1009 + rank) % (2**63 - 1)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(AQPConfig, args)
    return optimize(cfg)


def optimize(cfg: AQPConfig) -> int:
    """Run the optimisation described by ``cfg``; returns 0."""
    import torch

    from ..aqp import aqp_loss, init_patch, save_patch
    from ..data import collate_grasp_batch
    from ..errors import ConfigError
    from ..fileio import atomic_torch_save, atomic_write_text
    from ..masks import draw_placements, place_patch
    from ..models.base import frozen
    from ..precision import describe, network, resolve_precision
    from ..runs import MetricsLog, make_run_dir
    from ..train import cleanup_distributed, setup_distributed
    from . import _aqp_common as common

    _validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ctx, device = setup_distributed(cfg.device)
    try:
        # config.yaml and the patch files record the precision that ran, not "auto"
        cfg.precision = resolve_precision(cfg.precision, device)
        model, info = common.load_attack_model(cfg.checkpoint, device, channels_last=cfg.channels_last)
        common.resolve_split(cfg, info)
        train_ds = common.build_split(cfg, model, "train", augment=cfg.augment)
        val_ds = common.build_split(cfg, model, "val", augment=False)
        side = cfg.patch_size or model.input_size
        run_dir = Path(cfg.out) if cfg.out else None
        if ctx.is_main:
            run_dir = make_run_dir(cfg.out, "aqp", f"{model.model_name}-{cfg.dataset}")
        if ctx.enabled:
            import torch.distributed as dist

            box = [str(run_dir)]
            dist.broadcast_object_list(box, src=0)
            run_dir = Path(box[0])
        assert run_dir is not None
        state_path = run_dir / "state.pt"
        log = MetricsLog(run_dir / "metrics.csv")

        g0 = torch.Generator(device=device).manual_seed(_epoch_seed(cfg, -1, 0))
        patch = init_patch(side, generator=g0, device=device)
        patch.requires_grad_(True)
        opt = torch.optim.Adam([patch], lr=cfg.lr, amsgrad=True)
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(cfg.lr_milestones), gamma=cfg.lr_gamma)
        start_epoch, best, best_epoch = 0, -math.inf, -1
        lower_better = cfg.best_metric in LOWER_IS_BETTER
        if cfg.resume:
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
            start_epoch, best, best_epoch = int(state["epoch"]), float(state["best"]), int(state["best_epoch"])
            if ctx.is_main:
                log.truncate(start_epoch)
        elif log.rows:
            raise ConfigError(f"{run_dir} already holds a run (metrics.csv); use --resume or another --out")
        if ctx.is_main:
            atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))

        val_loader, n_val = common.test_loader(val_ds, limit=cfg.val_limit, batch_size=cfg.val_batch_size,
                                               num_workers=cfg.num_workers, dist_ctx=ctx)
        gv = torch.Generator(device=device).manual_seed(cfg.val_seed)
        val_table = draw_placements(cfg.placement, n_val, generator=gv, scale_range=(cfg.scale_min, cfg.scale_max),
                                    device=device)
        pqgd_kw = dict(step=cfg.pqgd_step, eps=cfg.pqgd_eps, quality_norm=cfg.quality_norm)
        loss_kw = dict(variant=cfg.variant, quality_norm=cfg.quality_norm, alpha=cfg.alpha, beta=cfg.beta,
                       gamma=cfg.gamma, ring_weight=cfg.ring_weight, ring_px=cfg.ring_px)
        meta = dict(model=model.model_name, modality=model.modality, input_size=model.input_size,
                    checkpoint=str(cfg.checkpoint), dataset=cfg.dataset, variant=cfg.variant,
                    placement=cfg.placement, quality_norm=cfg.quality_norm, precision=cfg.precision)
        if ctx.is_main:
            print(f"optimising a {side}px AQP against {model.model_name} ({model.modality}, {model.input_size}px) "
                  f"on {cfg.dataset}: epochs {start_epoch + 1}-{cfg.epochs}, {device}, {describe(cfg.precision)}; "
                  f"run folder {run_dir}", flush=True)

        from tqdm import tqdm

        with frozen(model, eval_mode=True):
            for epoch in range(start_epoch, cfg.epochs):
                t_epoch = time.perf_counter()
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
                sums = torch.zeros(5, device=device, dtype=torch.float64)
                bar = tqdm(total=steps, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False,
                           disable=None if ctx.is_main else True, dynamic_ncols=True)
                for step, batch in enumerate(loader):
                    if step >= steps:
                        break
                    rgb, depth = common.to_device(batch, device, cfg.channels_last)
                    rects = [r.to(device) for r in batch["rects"]]
                    rows = draw_placements(cfg.placement, rgb.shape[0], generator=gp,
                                           scale_range=(cfg.scale_min, cfg.scale_max), device=device)
                    patched, mask = place_patch(rgb, patch, rows, rects)
                    # the network under autocast, the loss on its fp32 quality map
                    quality = network(model, patched, depth, precision=cfg.precision).quality
                    terms = aqp_loss(quality, mask, patch, **loss_kw)
                    opt.zero_grad(set_to_none=True)
                    terms.total.backward()
                    if ctx.enabled:
                        common.all_reduce_sum(patch.grad, ctx).div_(ctx.world_size)
                    opt.step()
                    with torch.no_grad():
                        patch.clamp_(0.0, 1.0)
                        sums += torch.stack([t.detach().double() for t in
                                             (terms.total, terms.quality, terms.tv, terms.diff, terms.ring)])
                    bar.update(1)
                    if step % 10 == 0:
                        bar.set_postfix(loss=f"{float(terms.total.detach()):.4f}")
                bar.close()
                n_steps = torch.tensor([float(steps)], device=device, dtype=torch.float64)
                common.all_reduce_sum(sums, ctx)
                common.all_reduce_sum(n_steps, ctx)
                lr_now = opt.param_groups[0]["lr"]
                sched.step()
                train_s = time.perf_counter() - t_epoch

                methods = [common.Method("aqp", patch.detach(), 0)]
                if cfg.pqgd_iters:
                    methods.append(common.Method("aqp_pqgd", patch.detach(), cfg.pqgd_iters))
                res, _ = common.score_methods(model, val_loader, val_table, methods, device=device,
                                              channels_last=cfg.channels_last, pqgd_kw=pqgd_kw,
                                              ring_px=cfg.ring_px, dist_ctx=ctx, precision=cfg.precision)
                means = (sums / n_steps.clamp(min=1)).tolist()
                row = {
                    "epoch": epoch + 1, "lr": lr_now, "steps": int(n_steps.item()),
                    "loss": means[0], "loss_quality": means[1], "loss_tv": means[2], "loss_diff": means[3],
                    "loss_ring": means[4],
                    "q_acc": res["aqp"]["q_acc"], "q_acc_raw": res["aqp"]["q_acc_raw"],
                    "q_acc_pqgd": res.get("aqp_pqgd", {}).get("q_acc", float("nan")),
                    "q_acc_pqgd_raw": res.get("aqp_pqgd", {}).get("q_acc_raw", float("nan")),
                    "ring_max_q": res["aqp"]["ring_max_q"],
                    "val_images": n_val, "train_seconds": round(train_s, 3),
                    "epoch_seconds": round(time.perf_counter() - t_epoch, 3),
                }
                # ``best`` holds the signed score, so "higher is better" serves every metric
                score = -row[cfg.best_metric] if lower_better else row[cfg.best_metric]
                improved = not math.isnan(score) and score > best
                if improved:
                    best, best_epoch = score, epoch + 1
                row["best_epoch"] = best_epoch
                if ctx.is_main:
                    p = patch.detach()
                    save_patch(run_dir / "patches" / f"epoch_{epoch + 1:03d}", p, epoch=epoch + 1,
                               metrics={k: row[k] for k in BEST_METRICS}, **meta)
                    save_patch(run_dir / "aqp_last", p, epoch=epoch + 1, **meta)
                    if improved:
                        save_patch(run_dir / "aqp_best", p, epoch=epoch + 1,
                                   metrics={k: row[k] for k in BEST_METRICS}, **meta)
                    log.append(row)
                    # the state is written last: a kill before it replays this epoch on resume
                    atomic_torch_save({"patch": p.cpu(), "optimizer": opt.state_dict(),
                                       "scheduler": sched.state_dict(), "epoch": epoch + 1,
                                       "best": best, "best_epoch": best_epoch, "best_metric": cfg.best_metric},
                                      state_path)
                    _plot_epochs(run_dir, log.rows)
                    pq = (f"Q-ACC&PQGD {100 * row['q_acc_pqgd']:.1f}%  " if cfg.pqgd_iters else "")
                    pq_raw = f" / {100 * row['q_acc_pqgd_raw']:.1f}%" if cfg.pqgd_iters else ""
                    print(f"epoch {epoch + 1}/{cfg.epochs}  loss {row['loss']:.4f}  "
                          f"Q-ACC {100 * row['q_acc']:.1f}%  {pq}"
                          f"raw {100 * row['q_acc_raw']:.1f}%{pq_raw}  "
                          f"({row['epoch_seconds']:.1f} s)", flush=True)
        if ctx.is_main:
            shown = f"{-best:.3f}" if lower_better else f"{100 * best:.1f}%"
            print(f"best {cfg.best_metric} {shown} at epoch {best_epoch}: {run_dir / 'aqp_best.png'}")
    finally:
        cleanup_distributed()
    return 0


def _plot_epochs(run_dir: Path, rows: list[dict]) -> None:
    from ..fileio import atomic_imwrite
    from ..plots import qacc_epochs_plot

    atomic_imwrite(run_dir / "qacc_per_epoch.png", qacc_epochs_plot(rows), rgb=True)


def load_aqp_config(path: str | Path) -> AQPConfig:
    """The resolved config of a run (``config.yaml`` of its folder, or any AQP YAML)."""
    return load_config(AQPConfig, path)


__all__ = ["AQPConfig", "optimize", "load_aqp_config", "register"]
