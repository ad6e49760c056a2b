"""``qfaap eval``: O-ACC, Q-ACC, Q-ACC-raw and speed of a model with an AQP and PQGD (paper Tables I–VII).

The held-out split is scored without augmentation, with the patch placed
from a fixed seeded table (squares of random scale and position, or hand
silhouettes touching the object with ``--mask-shape hand``). Rows: the clean
image (its quality inside the same masks), a uniform-noise patch of the same
size and placement with and without PQGD (the control of SPEC §13), the AQP,
and AQP&PQGD for every N of ``--pqgd-iters``. O-ACC is the model's rectangle
accuracy on the clean images, repeated on each row as in the paper's tables.
Speeds are seconds per image (paste + PQGD + prediction), warm-up excluded,
at ``--precision`` (``auto``: bf16 autocast where the hardware has it; the
header line names the one that ran; Q-ACC and O-ACC are computed in fp32).
Beyond the paper, ``Ring max Q`` is the mean over images of the highest raw
quality in a ``--ring-px`` band around the mask: what an object touching the
patch keeps (lower than the ``original`` row = suppressed).

Run folder: ``results.csv`` / ``results.md`` (the table), ``table7.csv`` /
``table7.md`` and ``heatmap_iters.png`` (Q-ACC by N; with ``--sweep-epochs``
and a run folder as ``--patch``, by N and epoch as Fig. 8),
``overlays.png`` (Fig. 5–7) and ``config.yaml``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Sequence

from ..config import add_config_args, config_from_args, config_to_yaml
from ..precision import PRECISION_HELP


def _h(text: str) -> dict:
    return {"help": text}


@dataclass
class EvalConfig:
    checkpoint: str = field(default="", metadata=_h("trained model checkpoint"))
    patch: str = field(default="", metadata=_h("AQP: a .png or .pt file, or an optimize-aqp run folder"))
    dataset: Optional[Literal["cornell", "jacquard", "ocid"]] = field(
        default=None, metadata=_h("dataset loader (default: the checkpoint's training dataset)"))
    root: Optional[str] = field(default=None, metadata=_h("dataset folder (default: the checkpoint's)"))
    out: Optional[str] = field(default=None, metadata=_h("run folder (default runs/eval/<model>-<dataset>-<time>)"))
    pqgd_iters: list[int] = field(default_factory=lambda: [1], metadata=_h("PQGD iterations N, one or several"))
    pqgd_step: float = field(default=0.008, metadata=_h("PQGD step δ"))
    pqgd_eps: float = field(default=8 / 255, metadata=_h("PQGD projection radius ε"))
    quality_norm: Literal["minmax", "none"] = field(default="minmax", metadata=_h("PQGD quality normalisation"))
    mask_shape: Literal["square", "hand"] = field(default="square", metadata=_h("where the patch is pasted"))
    scale_min: float = field(default=0.1, metadata=_h("smallest random patch scale (squares)"))
    scale_max: float = field(default=1.0, metadata=_h("largest random patch scale (squares)"))
    noise: bool = field(default=True, metadata=_h("add the uniform-noise control rows"))
    threshold: float = field(default=0.5, metadata=_h("Q-ACC quality threshold"))
    ring_px: int = field(default=8, metadata=_h("band around the mask for the 'Ring max Q' column (0 = off)"))
    split: Literal["val", "train", "all"] = field(default="val", metadata=_h("which split to score"))
    split_mode: Optional[Literal["image", "object", "official"]] = field(
        default=None, metadata=_h("train/test split (default: the checkpoint's, else image)"))
    split_ratio: Optional[float] = field(
        default=None, metadata=_h("training fraction (default: the checkpoint's, else 0.9)"))
    split_seed: Optional[int] = field(
        default=None, metadata=_h("split shuffle seed (default: the checkpoint's, else 123)"))
    limit: Optional[int] = field(default=None, metadata=_h("score only the first N images"))
    batch_size: int = field(default=8, metadata=_h("images per batch (speeds are per image at this batch)"))
    seed: int = field(default=0, metadata=_h("seed of the placement table and the noise patch"))
    overlays: int = field(default=4, metadata=_h("images in overlays.png (0 = none)"))
    sweep_epochs: bool = field(default=False, metadata=_h("with a run folder as --patch: Fig. 8 over its epochs"))
    num_workers: int = field(default=0, metadata=_h("DataLoader workers"))
    device: str = field(default="auto", metadata=_h("auto, cpu, cuda or cuda:N"))
    channels_last: bool = field(default=True, metadata=_h("NHWC model and inputs on CPU"))
    precision: str = field(default="auto", metadata=_h(PRECISION_HELP))
    threads: Optional[int] = field(default=None, metadata=_h("torch intra-op threads"))
    progress: bool = field(default=True, metadata=_h("progress bar (on a terminal)"))


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[0],
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_args(p, EvalConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return evaluate(config_from_args(EvalConfig, args))


def resolve_patch_path(path: str) -> Path:
    """A patch file, or the best patch of an optimize-aqp run folder."""
    from ..errors import ConfigError

    if not path:
        raise ConfigError("--patch AQP.png (or an optimize-aqp run folder) is required")
    p = Path(path)
    if p.is_dir():
        for name in ("aqp_best.pt", "aqp_best.png", "aqp_last.pt"):
            if (p / name).is_file():
                return p / name
        raise ConfigError(f"{p} holds no aqp_best.pt / aqp_best.png (not an optimize-aqp run folder?)")
    if not p.is_file():
        raise ConfigError(f"patch not found: {p}")
    return p


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = lambda cells: "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def _pct(v: float) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}"


def _secs(v: float) -> str:
    return "—" if math.isnan(v) else f"{v:.4f}"


def evaluate(cfg: EvalConfig) -> int:
    import torch

    from ..aqp import load_patch
    from ..device import resolve_device
    from ..errors import ConfigError
    from ..fileio import atomic_imwrite, atomic_write_text, write_csv
    from ..masks import draw_placements
    from ..models.base import frozen
    from ..plots import heatmap, pqgd_overlays
    from ..precision import describe, resolve_precision
    from ..runs import make_run_dir
    from . import _aqp_common as common

    if not cfg.pqgd_iters or any(n < 0 for n in cfg.pqgd_iters):
        raise ConfigError(f"--pqgd-iters takes integers >= 0 (0: the patch alone), got {cfg.pqgd_iters}")
    if cfg.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {cfg.batch_size}")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    cfg.precision = resolve_precision(cfg.precision, device)   # config.yaml records what ran, not "auto"
    patch_path = resolve_patch_path(cfg.patch)
    model, info = common.load_attack_model(cfg.checkpoint, device, channels_last=cfg.channels_last)
    common.resolve_split(cfg, info)
    # a gray/RGBA image or a patch of another side is converted with a warning (SPEC §3: S = input size)
    patch = load_patch(patch_path, device, size=model.input_size)
    dataset = common.build_split(cfg, model, cfg.split, augment=False)
    loader, n = common.test_loader(dataset, limit=cfg.limit, batch_size=cfg.batch_size,
                                   num_workers=cfg.num_workers)
    g = torch.Generator(device=device).manual_seed(cfg.seed)
    table = draw_placements(cfg.mask_shape, n, generator=g, scale_range=(cfg.scale_min, cfg.scale_max),
                            device=device)
    noise = torch.rand(patch.shape, generator=g, device=device)
    iters = list(dict.fromkeys(int(i) for i in cfg.pqgd_iters))
    single = len(iters) == 1

    def pq_name(base: str, k: int) -> str:
        return f"{base}&PQGD" if single else f"{base}&PQGD (N={k})"

    methods = [common.Method("original", None, 0)]
    if cfg.noise:
        methods += [common.Method("noise", noise, 0), common.Method(pq_name("noise", iters[0]), noise, iters[0])]
    methods += [common.Method("AQP", patch, 0)] + [common.Method(pq_name("AQP", k), patch, k) for k in iters]
    pqgd_kw = dict(step=cfg.pqgd_step, eps=cfg.pqgd_eps, quality_norm=cfg.quality_norm)

    run_dir = make_run_dir(cfg.out, "eval", f"{model.model_name}-{cfg.dataset}")
    atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))
    with frozen(model, eval_mode=True):
        res, examples = common.score_methods(
            model, loader, table, methods, device=device, channels_last=cfg.channels_last, pqgd_kw=pqgd_kw,
            threshold=cfg.threshold, o_acc_for=("original",), timed=True, keep_examples=cfg.overlays,
            progress=cfg.progress, ring_px=cfg.ring_px, precision=cfg.precision)
        sweep = _sweep_epochs(cfg, model, loader, table, iters, device, pqgd_kw) if cfg.sweep_epochs else None

    o_acc = res["original"]["o_acc"]
    header = ["Method", "O-ACC (%)", "Q-ACC (%)", "Q-ACC-raw (%)", "Speed (s/image)"]
    if cfg.ring_px:
        header.append(f"Ring max Q ({cfg.ring_px} px)")
    csv_rows, md_rows = [], []
    for m in methods:
        r = res[m.name]
        csv_rows.append({"method": m.name, "pqgd_iters": m.iters, "o_acc": o_acc, "q_acc": r["q_acc"],
                         "q_acc_raw": r["q_acc_raw"], "seconds_per_image": r["seconds_per_image"],
                         "ring_max_q": r["ring_max_q"], "images": r["images"], "mask_shape": cfg.mask_shape})
        md_rows.append([m.name, _pct(o_acc), _pct(r["q_acc"]), _pct(r["q_acc_raw"]), _secs(r["seconds_per_image"])])
        if cfg.ring_px:
            md_rows[-1].append(f"{r['ring_max_q']:.3f}")
    protocol = (f"{model.model_name} ({model.modality}, {model.input_size}px) on {cfg.dataset} {cfg.split} split "
                f"({cfg.split_mode}-wise, seed {cfg.split_seed}), {n} images, {cfg.mask_shape} masks "
                f"(placement seed {cfg.seed}), patch {patch_path.name} {tuple(patch.shape[1:])}, "
                f"PQGD δ={cfg.pqgd_step:g} ε={cfg.pqgd_eps:.4g}, batch {cfg.batch_size}, {device.type}"
                f"{'' if device.type != 'cpu' else f' ({torch.get_num_threads()} threads)'}, "
                f"{describe(cfg.precision)}, torch {torch.__version__}")
    table_md = markdown_table(header, md_rows)
    t7_header = ["Iteration Number N", *map(str, iters)]
    t7_rows = [["Q-ACC (%)", *(_pct(res[pq_name('AQP', k)]["q_acc"]) for k in iters)],
               ["Q-ACC-raw (%)", *(_pct(res[pq_name('AQP', k)]["q_acc_raw"]) for k in iters)]]
    t7_md = markdown_table(t7_header, t7_rows)
    write_csv(run_dir / "results.csv", csv_rows)
    write_csv(run_dir / "table7.csv", [{"pqgd_iters": k, "q_acc": res[pq_name("AQP", k)]["q_acc"],
                                        "q_acc_raw": res[pq_name("AQP", k)]["q_acc_raw"]} for k in iters])
    atomic_write_text(run_dir / "results.md", f"{protocol}\n\n{table_md}\n")
    atomic_write_text(run_dir / "table7.md", f"{protocol}\n\n{t7_md}\n")
    import numpy as np

    grid = np.array([[100 * res[pq_name("AQP", k)][key] for k in iters] for key in ("q_acc", "q_acc_raw")])
    atomic_imwrite(run_dir / "heatmap_iters.png",
                   heatmap(grid, ["Q-ACC", "Q-ACC-raw"], [str(k) for k in iters],
                           title="AQP&PQGD Q-ACC (%) by iterations N"), rgb=True)
    if sweep is not None:
        epochs, values = sweep
        write_csv(run_dir / "heatmap_epochs.csv",
                  [{"pqgd_iters": k, **{f"epoch_{e}": values[i][j] for j, e in enumerate(epochs)}}
                   for i, k in enumerate(iters)])
        atomic_imwrite(run_dir / "heatmap_epochs.png",
                       heatmap(100 * np.asarray(values), [f"N={k}" for k in iters], [str(e) for e in epochs],
                               title="AQP&PQGD Q-ACC (%) by iterations N and epoch"), rgb=True)
    if examples:
        atomic_imwrite(run_dir / "overlays.png", pqgd_overlays(examples, "AQP", pq_name("AQP", iters[-1])), rgb=True)
    print(protocol)
    print()
    print(table_md)
    if not single:
        print()
        print(t7_md)
    print(f"\nresults in {run_dir}")
    return 0


def _sweep_epochs(cfg: EvalConfig, model, loader, table, iters, device, pqgd_kw):
    """Q-ACC of AQP&PQGD for every saved epoch patch of a run folder (Fig. 8): ``(epochs, N×epochs)``."""
    from ..aqp import load_patch
    from ..errors import ConfigError
    from . import _aqp_common as common

    folder = Path(cfg.patch) / "patches"
    files = sorted(folder.glob("epoch_*.pt"))
    if not Path(cfg.patch).is_dir() or not files:
        raise ConfigError(f"--sweep-epochs needs an optimize-aqp run folder as --patch (no {folder}/epoch_*.pt)")
    epochs, cols = [], []
    for f in files:
        p = load_patch(f, device, size=model.input_size)
        ms = [common.Method(f"N={k}", p, k) for k in iters]
        res, _ = common.score_methods(model, loader, table, ms, device=device, channels_last=cfg.channels_last,
                                      pqgd_kw=pqgd_kw, threshold=cfg.threshold, precision=cfg.precision)
        epochs.append(int(f.stem.split("_")[1]))
        cols.append([res[f"N={k}"]["q_acc"] for k in iters])
    return epochs, [list(r) for r in zip(*cols)]
