"""O-ACC, Q-ACC, Q-ACC-raw and speed of a model with an AQP and PQGD (paper Tables I–VII): :func:`evaluate`.

The held-out split is scored without augmentation, with the patch placed
from a fixed seeded table (squares of random scale and position, or hand
silhouettes touching the object with ``mask_shape="hand"``). Rows: the clean
image (its quality inside the same masks), a uniform-noise patch of the same
size and placement with and without PQGD (the control of SPEC §13), the AQP,
and AQP&PQGD for every N of ``pqgd_iters``. O-ACC is the model's rectangle
accuracy on the clean images, repeated on each row as in the paper's tables.
Speeds are seconds per image (paste + PQGD + prediction), warm-up excluded,
at ``precision`` (``auto``: bf16 autocast where the hardware has it; the
protocol line names the one that ran; Q-ACC and O-ACC are computed in fp32).
Beyond the paper, ``ring_max_q`` is the mean over images of the highest raw
quality in a ``ring_px`` band around the mask: what an object touching the
patch keeps (lower than the ``original`` row = suppressed).

:func:`evaluate` returns the tables as data (:class:`EvalResult`) and writes
nothing; :meth:`EvalResult.write` writes the run folder ``qfaap eval`` makes:
``results.csv`` / ``results.md`` (the table), ``table7.csv`` / ``table7.md``
and ``heatmap_iters.png`` (Q-ACC by N; with ``sweep_epochs`` and a run folder
as ``patch``, ``heatmap_epochs.{csv,png}`` by N and epoch as Fig. 8),
``overlays.png`` (Fig. 5–7) and ``config.yaml``::

    from qfaap.evaluate import evaluate
    result = evaluate(checkpoint="runs/train/gr/best.pt", patch="runs/aqp/gr", pqgd_iters=[1, 5])
    result.row("AQP")["q_acc"], result.markdown()
    result.write("runs/eval/gr")

Nothing here imports torch at module level, so :class:`EvalConfig` loads for ``qfaap --help``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Literal, Optional, Sequence

from ..config import (DatasetName, SplitMode, build_config, channels_last_field, checkpoint_dataset_field,
                      checkpoint_field, checkpoint_root_field, checkpoint_split_mode_field,
                      checkpoint_split_ratio_field, checkpoint_split_seed_field, compile_field, config_to_yaml,
                      device_field, num_workers_field, patch_field, precision_field, setting, threads_field)
from ..errors import ConfigError

if TYPE_CHECKING:   # annotations only: torch loads when an evaluation runs
    import torch

    from .scoring import Method

Log = Callable[[str], None]


@dataclass
class EvalConfig:
    """Everything an evaluation needs; every field is a YAML key and a ``qfaap eval`` flag."""

    checkpoint: str = checkpoint_field()
    patch: str = patch_field("", "AQP: a .png or .pt file, or an optimize-aqp run folder")
    dataset: Optional[DatasetName] = checkpoint_dataset_field()
    root: Optional[str] = checkpoint_root_field()
    out: Optional[str] = setting(None, "run folder (default runs/eval/<model>-<dataset>-<time>)")
    pqgd_iters: list[int] = setting([1], "PQGD iterations N, one or several")
    pqgd_step: float = setting(0.008, "PQGD step δ")
    pqgd_eps: float = setting(8 / 255, "PQGD projection radius ε")
    quality_norm: Literal["minmax", "none"] = setting("minmax", "PQGD quality normalisation")
    mask_shape: Literal["square", "hand"] = setting("square", "where the patch is pasted")
    scale_min: float = setting(0.1, "smallest random patch scale (squares)")
    scale_max: float = setting(1.0, "largest random patch scale (squares)")
    noise: bool = setting(True, "add the uniform-noise control rows")
    threshold: float = setting(0.5, "Q-ACC quality threshold")
    ring_px: int = setting(8, "band around the mask for the 'Ring max Q' column (0 = off)")
    o_acc_protocol: Literal["exact", "reference"] = setting(
        "exact", "how O-ACC reads and scores the top grasp: exact (qfaap: width x S/2, cos/sin blurred, global "
                 "peak, exact IoU) or reference (the GR-ConvNet / QFAAP authors' code: width x 150, raw angle "
                 "blurred, 20 px border, rasterised IoU); name it beside any O-ACC compared with a paper")
    split: Literal["val", "train", "all"] = setting("val", "which split to score")
    split_mode: Optional[SplitMode] = checkpoint_split_mode_field()
    split_ratio: Optional[float] = checkpoint_split_ratio_field()
    split_seed: Optional[int] = checkpoint_split_seed_field()
    limit: Optional[int] = setting(None, "score only the first N images")
    batch_size: int = setting(8, "images per batch (speeds are per image at this batch)")
    seed: int = setting(0, "seed of the placement table and the noise patch")
    overlays: int = setting(4, "images in overlays.png (0 = none)")
    sweep_epochs: bool = setting(False, "with a run folder as --patch: Fig. 8 over its epochs")
    num_workers: int = num_workers_field()
    device: str = device_field()
    channels_last: bool = channels_last_field()
    precision: str = precision_field()
    compile: bool = compile_field()
    threads: Optional[int] = threads_field()
    progress: bool = setting(True, "progress bar (on a terminal)")


def resolve_patch_path(path: str) -> Path:
    """A patch file, or the best patch of an optimize-aqp run folder."""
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


def pq_name(base: str, k: int, n_iters: int) -> str:
    """The row name of ``base`` (``AQP`` or ``noise``) refined by ``k`` PQGD iterations, of ``n_iters`` Ns > 0 scored.

    N = 0 is ``base`` itself; with one N > 0 the row is ``base&PQGD`` (the paper's name); with several, each
    names its N.
    """
    if k == 0:
        return base
    return f"{base}&PQGD" if n_iters == 1 else f"{base}&PQGD (N={k})"


def refined_iters(iters: Sequence[int]) -> list[int]:
    """The Ns that refine the patch (N = 0 is the AQP row itself, not an AQP&PQGD row)."""
    return [k for k in iters if k > 0]


@dataclass
class EvalResult:
    """The tables of one evaluation, as data; :meth:`write` turns them into the run folder's files."""

    #: one row per method, in table order: method, pqgd_iters, o_acc, q_acc, q_acc_raw,
    #: seconds_per_image, ring_max_q, images, mask_shape (fractions, not percent)
    rows: list[dict[str, Any]]
    #: Table VII: one row per N of ``pqgd_iters``: pqgd_iters, q_acc, q_acc_raw (of AQP&PQGD)
    table7: list[dict[str, Any]]
    #: one line naming what was scored (model, split, images, masks, patch, PQGD, device, precision, torch)
    protocol: str
    #: the settings that ran (checkpoint, split and precision resolved)
    config: EvalConfig = field(repr=False)
    #: the scored network's zoo name (the default run folder is named after it)
    model_name: str = ""
    #: with ``sweep_epochs``: ``(epochs, q_acc[N][epoch])``
    sweep: tuple[list[int], list[list[float]]] | None = field(default=None, repr=False)
    #: images, masks and quality maps of the first ``overlays`` images (for overlays.png)
    examples: list[dict] = field(default_factory=list, repr=False)
    #: the patch when it was given as a tensor (:meth:`write` saves it as ``aqp.{png,pt}``); else None
    patch_tensor: Any = field(default=None, repr=False)

    @property
    def iters(self) -> list[int]:
        return [int(r["pqgd_iters"]) for r in self.table7]

    def pq_name(self, base: str, k: int) -> str:
        """The row name of ``base`` (``AQP`` or ``noise``) refined by ``k`` PQGD iterations."""
        return pq_name(base, k, len(refined_iters(self.iters)))

    def row(self, method: str) -> dict[str, Any]:
        """The row of ``method`` (e.g. ``"original"``, ``"AQP"``, ``"AQP&PQGD"``)."""
        for r in self.rows:
            if r["method"] == method:
                return r
        raise KeyError(f"no row {method!r}; rows: {', '.join(r['method'] for r in self.rows)}")

    def markdown(self) -> str:
        """The paper's table: Method | O-ACC | Q-ACC | Q-ACC-raw | Speed (| Ring max Q)."""
        ring = self.config.ring_px
        header = ["Method", "O-ACC (%)", "Q-ACC (%)", "Q-ACC-raw (%)", "Speed (s/image)"]
        if ring:
            header.append(f"Ring max Q ({ring} px)")
        lines = []
        for r in self.rows:
            cells = [r["method"], _pct(r["o_acc"]), _pct(r["q_acc"]), _pct(r["q_acc_raw"]),
                     _secs(r["seconds_per_image"])]
            if ring:
                cells.append(f"{r['ring_max_q']:.3f}")
            lines.append(cells)
        return markdown_table(header, lines)

    def table7_markdown(self) -> str:
        """Table VII: AQP&PQGD Q-ACC and Q-ACC-raw by the number of iterations N."""
        return markdown_table(["Iteration Number N", *(str(r["pqgd_iters"]) for r in self.table7)],
                              [["Q-ACC (%)", *(_pct(r["q_acc"]) for r in self.table7)],
                               ["Q-ACC-raw (%)", *(_pct(r["q_acc_raw"]) for r in self.table7)]])

    def text(self) -> str:
        """What ``qfaap eval`` prints: the protocol line, the table, and Table VII when N takes several values."""
        parts = [self.protocol, "", self.markdown()]
        if len(self.table7) > 1:
            parts += ["", self.table7_markdown()]
        return "\n".join(parts)

    def write(self, out: str | Path | None = None) -> Path:
        """Write the run folder (``out``, default ``config.out``, else ``runs/eval/<model>-<dataset>-<time>``)."""
        import numpy as np

        from ..fileio import atomic_imwrite, atomic_write_text, write_csv
        from ..plots import heatmap, pqgd_overlays
        from ..runs import make_run_dir

        cfg = self.config
        run_dir = make_run_dir(out if out is not None else cfg.out, "eval", f"{self.model_name}-{cfg.dataset}")
        if self.patch_tensor is not None:
            from .patch import save_patch

            # a patch from memory is kept with the run, and config.yaml names it: the run can be repeated
            save_patch(run_dir / "aqp", self.patch_tensor)
            cfg = dataclasses.replace(cfg, patch=str(run_dir / "aqp.pt"))
        atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))
        write_csv(run_dir / "results.csv", self.rows)
        if self.table7:
            write_csv(run_dir / "table7.csv", self.table7)
        atomic_write_text(run_dir / "results.md", f"{self.protocol}\n\n{self.markdown()}\n")
        if not self.table7:   # no AQP: the original row is the whole result
            return run_dir
        atomic_write_text(run_dir / "table7.md", f"{self.protocol}\n\n{self.table7_markdown()}\n")
        iters = self.iters
        grid = np.array([[100 * r[key] for r in self.table7] for key in ("q_acc", "q_acc_raw")])
        atomic_imwrite(run_dir / "heatmap_iters.png",
                       heatmap(grid, ["Q-ACC", "Q-ACC-raw"], [str(k) for k in iters],
                               title="AQP&PQGD Q-ACC (%) by iterations N"), rgb=True)
        if self.sweep is not None:
            epochs, values = self.sweep
            write_csv(run_dir / "heatmap_epochs.csv",
                      [{"pqgd_iters": k, **{f"epoch_{e}": values[i][j] for j, e in enumerate(epochs)}}
                       for i, k in enumerate(iters)])
            atomic_imwrite(run_dir / "heatmap_epochs.png",
                           heatmap(100 * np.asarray(values), [f"N={k}" for k in iters], [str(e) for e in epochs],
                                   title="AQP&PQGD Q-ACC (%) by iterations N and epoch"), rgb=True)
        if self.examples:
            atomic_imwrite(run_dir / "overlays.png",
                           pqgd_overlays(self.examples, "AQP", self.pq_name("AQP", iters[-1])), rgb=True)
        return run_dir


def _eval_config(cfg: EvalConfig | None, overrides: dict[str, Any], log: Log | None
                 ) -> tuple[EvalConfig, torch.Tensor | None]:
    """A checked private copy of ``cfg`` with ``overrides``, model files resolved; and the patch if it is a tensor."""
    import torch

    from ..shipped.registry import resolve_model_files

    values = {**dataclasses.asdict(cfg if cfg is not None else EvalConfig()), **overrides}
    patch_tensor = values["patch"] if isinstance(values["patch"], torch.Tensor) else None
    if patch_tensor is not None:
        values["patch"] = ""
    cfg = build_config(EvalConfig, values, source="evaluate")
    if patch_tensor is not None and cfg.sweep_epochs:
        raise ConfigError("sweep_epochs scores the epochs of an optimize-aqp run folder: give its folder as patch, "
                          "not a tensor")
    if not cfg.pqgd_iters or any(n < 0 for n in cfg.pqgd_iters):
        raise ConfigError(f"--pqgd-iters takes integers >= 0 (0: the patch alone), got {cfg.pqgd_iters}")
    if cfg.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {cfg.batch_size}")
    cfg.checkpoint, cfg.patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=patch_tensor is None,
                                                    log=log)
    if not cfg.patch and patch_tensor is None:
        if cfg.sweep_epochs:
            raise ConfigError("--sweep-epochs scores an optimize-aqp run folder: name it with --patch")
        if log is not None:
            log("patch: none (a checkpoint of your own has no shipped AQP): the original rows only; "
                "--patch adds the AQP rows")
    return cfg, patch_tensor


def _load(cfg: EvalConfig, patch_tensor: torch.Tensor | None
          ) -> tuple[torch.device, Any, torch.Tensor | None, Path | None]:
    """The device, the frozen-ready model and the patch at its input size (None without one):
    ``(device, model, patch, path)``.

    Also fills ``cfg``'s precision and unset split fields (config.yaml records what ran, not "auto").
    """
    import torch

    from ..runtime.device import resolve_device
    from ..runtime.precision import resolve_precision
    from .patch import check_patch, load_patch
    from .scoring import load_attack_model, resolve_split

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    cfg.precision = resolve_precision(cfg.precision, device)   # config.yaml records what ran, not "auto"
    patch_path = resolve_patch_path(cfg.patch) if patch_tensor is None and cfg.patch else None
    model, info = load_attack_model(cfg.checkpoint, device, channels_last=cfg.channels_last, compile=cfg.compile)
    resolve_split(cfg, info)
    # a gray/RGBA image or a patch of another side is converted with a warning (SPEC §3: S = input size)
    if patch_tensor is not None:
        patch = check_patch(patch_tensor, device, size=model.input_size, name="evaluate(patch=tensor)")
    else:
        patch = load_patch(patch_path, device, size=model.input_size) if patch_path is not None else None
    return device, model, patch, patch_path


def _test_set(cfg: EvalConfig, model, device: torch.device) -> tuple[Any, int, Any, torch.Tensor]:
    """The test loader, its size, the seeded placement table and the noise patch (same generator, in that order).

    The noise patch has the AQP's side (the model's input size), so a run without an AQP places the same masks.
    """
    import torch

    from .masks import draw_placements
    from .scoring import build_split, test_loader

    dataset = build_split(cfg, model, cfg.split, augment=False)
    loader, n = test_loader(dataset, limit=cfg.limit, batch_size=cfg.batch_size, num_workers=cfg.num_workers)
    g = torch.Generator(device=device).manual_seed(cfg.seed)
    table = draw_placements(cfg.mask_shape, n, generator=g, scale_range=(cfg.scale_min, cfg.scale_max),
                            device=device)
    side = model.input_size
    noise = torch.rand((3, side, side), generator=g, device=device)
    return loader, n, table, noise


def _methods(cfg: EvalConfig, patch: torch.Tensor | None, noise: torch.Tensor, iters: list[int]) -> list[Method]:
    """The table's rows in order: original, noise and noise&PQGD (with ``cfg.noise``), AQP, AQP&PQGD per N > 0.

    Without an AQP only the original row; N = 0 adds no AQP&PQGD row (it would repeat the AQP row).
    """
    from .scoring import Method

    methods = [Method("original", None, 0)]
    if patch is None:
        return methods
    refined = refined_iters(iters)
    if cfg.noise:
        methods.append(Method("noise", noise, 0))
        if refined:
            methods.append(Method(pq_name("noise", refined[0], len(refined)), noise, refined[0]))
    methods.append(Method("AQP", patch, 0))
    methods += [Method(pq_name("AQP", k, len(refined)), patch, k) for k in refined]
    return methods


def _rows(cfg: EvalConfig, methods: list[Method], res: dict[str, dict]) -> list[dict[str, Any]]:
    """One results row per method; O-ACC is the clean images' on every row, as in the paper's tables."""
    o_acc = res["original"]["o_acc"]
    return [{"method": m.name, "pqgd_iters": m.iters, "o_acc": o_acc, "q_acc": res[m.name]["q_acc"],
             "q_acc_raw": res[m.name]["q_acc_raw"], "seconds_per_image": res[m.name]["seconds_per_image"],
             "ring_max_q": res[m.name]["ring_max_q"], "images": res[m.name]["images"], "mask_shape": cfg.mask_shape}
            for m in methods]


def _table7(res: dict[str, dict], iters: list[int]) -> list[dict[str, Any]]:
    """Table VII: AQP&PQGD Q-ACC and Q-ACC-raw per N (N = 0: the AQP row); empty without an AQP."""
    if "AQP" not in res:
        return []
    n = len(refined_iters(iters))
    return [{"pqgd_iters": k, "q_acc": res[pq_name("AQP", k, n)]["q_acc"],
             "q_acc_raw": res[pq_name("AQP", k, n)]["q_acc_raw"]} for k in iters]


def _protocol(cfg: EvalConfig, model, n: int, patch: torch.Tensor | None, patch_path: Path | None,
              device: torch.device) -> str:
    """The line naming what was scored: model, split, images, masks, patch, PQGD, device, precision, torch."""
    import torch

    from ..runtime.precision import describe

    if patch is None:
        what = "no AQP"
    else:
        what = f"patch {patch_path.name if patch_path else 'tensor'} {tuple(patch.shape[1:])}"
    return (f"{model.model_name} ({model.inputs}) on {cfg.dataset} {cfg.split} split "
            f"({cfg.split_mode}-wise, seed {cfg.split_seed}), {n} images, O-ACC protocol {cfg.o_acc_protocol}, "
            f"{cfg.mask_shape} masks (placement seed {cfg.seed}), {what}, "
            f"PQGD δ={cfg.pqgd_step:g} ε={cfg.pqgd_eps:.4g}, batch {cfg.batch_size}, {device.type}"
            f"{'' if device.type != 'cpu' else f' ({torch.get_num_threads()} threads)'}, "
            f"{describe(cfg.precision)}{', torch.compile' if cfg.compile else ''}, torch {torch.__version__}")


def evaluate(cfg: EvalConfig | None = None, *, log: Log | None = None, **overrides: Any) -> EvalResult:
    """Score ``cfg`` (default :class:`EvalConfig`, then ``overrides``); returns the tables, writes nothing.

    ``patch`` (here or in ``overrides``) may also be a 3×S×S tensor in [0, 1],
    e.g. :attr:`qfaap.aqp.AQPResult.patch`. Without ``checkpoint`` the shipped
    default model is scored, and without ``patch`` the shipped AQP of a shipped
    model; ``log`` receives a line for each default taken. ``cfg`` is not modified.
    """
    from ..models.base import frozen
    from .scoring import score_methods

    cfg, patch_tensor = _eval_config(cfg, overrides, log)
    device, model, patch, patch_path = _load(cfg, patch_tensor)
    loader, n, table, noise = _test_set(cfg, model, device)
    iters = list(dict.fromkeys(int(i) for i in cfg.pqgd_iters))
    methods = _methods(cfg, patch, noise, iters)
    pqgd_kw = dict(step=cfg.pqgd_step, eps=cfg.pqgd_eps, quality_norm=cfg.quality_norm)
    with frozen(model, eval_mode=True):
        res, examples = score_methods(
            model, loader, table, methods, device=device, channels_last=cfg.channels_last, pqgd_kw=pqgd_kw,
            threshold=cfg.threshold, o_acc_for=("original",), timed=True,
            keep_examples=cfg.overlays if patch is not None else 0, progress=cfg.progress, ring_px=cfg.ring_px,
            precision=cfg.precision, o_acc_protocol=cfg.o_acc_protocol, mask_patch=noise)
        sweep = _sweep_epochs(cfg, model, loader, table, iters, device, pqgd_kw) if cfg.sweep_epochs else None
    return EvalResult(rows=_rows(cfg, methods, res), table7=_table7(res, iters),
                      protocol=_protocol(cfg, model, n, patch, patch_path, device), config=cfg,
                      model_name=model.model_name, sweep=sweep, examples=examples,
                      patch_tensor=None if patch_tensor is None else patch.detach().cpu())


def write_eval(result: EvalResult, out: str | Path | None = None) -> Path:
    """:meth:`EvalResult.write` as a function: the run folder of ``result``; returns it."""
    return result.write(out)


def _sweep_epochs(cfg: EvalConfig, model, loader, table, iters: list[int], device: torch.device,
                  pqgd_kw: dict) -> tuple[list[int], list[list[float]]]:
    """Q-ACC of AQP&PQGD for every saved epoch patch of a run folder (Fig. 8): ``(epochs, N×epochs)``."""
    from .patch import load_patch
    from .scoring import Method, score_methods

    folder = Path(cfg.patch) / "patches"
    files = sorted(folder.glob("epoch_*.pt"))
    if not Path(cfg.patch).is_dir() or not files:
        raise ConfigError(f"--sweep-epochs needs an optimize-aqp run folder as --patch (no {folder}/epoch_*.pt)")
    epochs, cols = [], []
    for f in files:
        p = load_patch(f, device, size=model.input_size)
        ms = [Method(f"N={k}", p, k) for k in iters]
        res, _ = score_methods(model, loader, table, ms, device=device, channels_last=cfg.channels_last,
                               pqgd_kw=pqgd_kw, threshold=cfg.threshold, precision=cfg.precision)
        epochs.append(int(f.stem.split("_")[1]))
        cols.append([res[f"N={k}"]["q_acc"] for k in iters])
    return epochs, [list(r) for r in zip(*cols)]
