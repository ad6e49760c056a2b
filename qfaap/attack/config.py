"""The settings of an AQP optimisation (``qfaap optimize-aqp``, :func:`qfaap.aqp.optimize_aqp`).

Importable without torch, so ``qfaap --help`` stays fast; :mod:`qfaap.aqp`
re-exports :class:`AQPConfig` next to the optimiser.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from ..config import (DatasetName, SplitMode, channels_last_field, checkpoint_dataset_field, checkpoint_field,
                      checkpoint_root_field, checkpoint_split_mode_field, checkpoint_split_ratio_field,
                      checkpoint_split_seed_field, compile_field, device_field, load_config, num_workers_field,
                      precision_field, setting, threads_field)
from ..errors import ConfigError
from ..runtime.precision import check_precision

#: the validation metrics that can pick ``aqp_best`` (columns of ``metrics.csv``)
BEST_METRICS = ("q_acc", "q_acc_raw", "q_acc_pqgd", "q_acc_pqgd_raw", "ring_max_q")
#: metrics where a smaller value is better (the patch should leave its surroundings dull)
LOWER_IS_BETTER = ("ring_max_q",)


@dataclass
class AQPConfig:
    """Everything an AQP optimisation needs; every field is a YAML key and a ``--flag``."""

    checkpoint: str = checkpoint_field()
    dataset: Optional[DatasetName] = checkpoint_dataset_field()
    root: Optional[str] = checkpoint_root_field()
    out: Optional[str] = setting(None, "run folder (default runs/aqp/<model>-<dataset>-<time>)")
    epochs: int = setting(50, "epochs")
    batch_size: int = setting(8, "images per step (per process under torchrun)")
    batches_per_epoch: Optional[int] = setting(None, "cap on steps per epoch (CPU budget)")
    lr: float = setting(0.03, "Adam (AMSGrad) learning rate")
    lr_milestones: list[int] = setting([30, 40], "epochs where lr ×= lr_gamma")
    lr_gamma: float = setting(0.1, "lr decay factor")
    variant: Literal["paper", "reference"] = setting("paper", "AQP loss variant")
    quality_norm: Literal["minmax", "none"] = setting("minmax", "quality normalisation")
    alpha: float = setting(0.1, "variance weight (paper variant)")
    beta: float = setting(0.1, "TV weight (paper variant)")
    gamma: float = setting(0.5, "difference-loss weight (paper variant)")
    patch_size: Optional[int] = setting(None, "patch side (default: the model's input size)")
    scale_min: float = setting(0.1, "smallest random patch scale")
    scale_max: float = setting(1.0, "largest random patch scale")
    placement: Literal["square", "hand"] = setting(
        "square", "squares at random positions (paper) or hand silhouettes touching an object")
    ring_weight: float = setting(0.0, "λ of the neighbourhood term (0 = off)")
    ring_px: int = setting(8, "width r of the band around the mask, pixels")
    pqgd_iters: int = setting(1, "PQGD iterations for the AQP&PQGD validation")
    pqgd_step: float = setting(0.008, "PQGD step δ")
    pqgd_eps: float = setting(8 / 255, "PQGD projection radius ε")
    augment: bool = setting(True, "random zoom/rotation of training images")
    val_limit: Optional[int] = setting(None, "score only the first N held-out images")
    val_batch_size: int = setting(8, "batch size of the validation pass")
    val_seed: int = setting(0, "seed of the fixed validation placements")
    best_metric: Literal[BEST_METRICS] = setting(  # type: ignore[valid-type]
        "q_acc", "validation metric that picks aqp_best; ring_max_q (lowest wins) is the mean best raw quality "
                 "in the ring_px band around the patch, what a neighbourhood-term patch should lower")
    split_mode: Optional[SplitMode] = checkpoint_split_mode_field()
    split_ratio: Optional[float] = checkpoint_split_ratio_field()
    split_seed: Optional[int] = checkpoint_split_seed_field()
    seed: int = setting(0, "seed of the patch init, batch order and placements")
    num_workers: int = num_workers_field()
    device: str = device_field()
    channels_last: bool = channels_last_field()
    precision: str = precision_field()
    compile: bool = compile_field()
    threads: Optional[int] = threads_field()
    resume: bool = setting(False, "continue the run in --out from its last epoch")


def validate_aqp_config(cfg: AQPConfig) -> None:
    """One-line :class:`ConfigError` for a value the optimiser cannot run with."""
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


def load_aqp_config(path: str | Path) -> AQPConfig:
    """The resolved config of a run (``config.yaml`` of its folder, or any AQP YAML)."""
    return load_config(AQPConfig, path)
