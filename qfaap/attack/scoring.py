"""Scoring patches on a held-out split: what :func:`qfaap.aqp.optimize_aqp` and :func:`qfaap.evaluate.evaluate` share.

Loading the frozen model for an attack, building the split it was held out
from (the checkpoint's own by default), the loader of a test set in a fixed
order, and the scoring pass over it with a fixed table of placements: Q-ACC,
Q-ACC-raw, O-ACC, ring max Q and speed per image for each :class:`Method`,
summed over torchrun ranks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import torch
from torch import Tensor

from ..config import DEFAULT_SPLIT
from ..errors import CheckpointError, ConfigError
from ..runtime.distributed import all_reduce_sum

# ----------------------------------------------------------------------------- model and data


def load_attack_model(checkpoint: str, device: torch.device, *, channels_last: bool = True, compile: bool = False):
    """The checkpoint's model, frozen-ready in eval mode on ``device`` (NHWC on CPU when asked).

    With ``compile`` its forward runs through ``torch.compile`` (:mod:`qfaap.runtime.compile`): the attack steps
    around it (PQGD's sign step, the AQP's Adam step) stay eager.
    """
    from ..models.checkpoint import load_checkpoint
    from ..runtime.compile import compile_network

    if not checkpoint:
        raise ConfigError("--checkpoint MODEL.pt is required")
    model, info = load_checkpoint(checkpoint, device)
    if model.modality == "depth":
        raise CheckpointError(
            f"{checkpoint}: {model.model_name} reads depth only; the AQP and PQGD act on RGB (SPEC §2), "
            "so use an rgb or rgbd model")
    if channels_last and device.type == "cpu":
        model = model.to(memory_format=torch.channels_last)
    return compile_network(model, compile), info


SPLIT_FALLBACK = {"dataset": "cornell", "root": "", **DEFAULT_SPLIT}


def resolve_split(cfg: Any, info: dict) -> None:
    """Fill ``cfg``'s unset dataset/root/split fields from the checkpoint's training config.

    So by default the patch is scored on the very images the model was held
    out from; a value given on the command line or in a YAML file wins.
    """
    train_cfg = info.get("train_config") or {}
    for key, fallback in SPLIT_FALLBACK.items():
        if getattr(cfg, key) is None:
            value = train_cfg.get(key)
            setattr(cfg, key, fallback if value is None else value)


def build_split(cfg: Any, model, split: str, *, augment: bool):
    """``cfg.dataset`` at the model's modality and input size (cfg: dataset, root, split_*)."""
    from ..data import build_dataset

    if not cfg.root:
        raise ConfigError("--root DATASET_FOLDER is required (the checkpoint does not name one)")
    from ..errors import DatasetError

    ds = build_dataset(cfg.dataset, cfg.root, split=split, modality=model.modality,
                       input_size=model.input_size, augment=augment, split_mode=cfg.split_mode,
                       split_ratio=cfg.split_ratio, seed=cfg.split_seed)
    # Images are resized to the model's input size, so any size fits; a modality the data
    # cannot feed (an RGB-D model on samples without depth) fails here, before any run folder.
    try:
        ds[0]
    except DatasetError as exc:
        raise DatasetError(f"checkpoint {cfg.checkpoint} ({model.model_name}, {model.modality}, "
                           f"{model.input_size} px) does not fit {cfg.dataset} at {cfg.root}: {exc}") from None
    return ds


class IndexedSubset(torch.utils.data.Dataset):
    """The items ``indices`` of a dataset, each tagged with its index into the full test table."""

    def __init__(self, dataset, indices: Sequence[int]):
        self.dataset, self.indices = dataset, list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict:
        item = dict(self.dataset[self.indices[i]])
        item["index"] = self.indices[i]
        return item


def collate_indexed(items: list[dict]) -> dict:
    from ..data import collate_grasp_batch

    batch = collate_grasp_batch(items)
    batch["index"] = torch.tensor([it["index"] for it in items], dtype=torch.long)
    return batch


def test_loader(dataset, *, limit: int | None, batch_size: int, num_workers: int = 0,
                dist_ctx=None):
    """The first ``limit`` items of ``dataset`` (all when None), sharded over ranks, in order."""
    n = len(dataset) if limit is None else min(int(limit), len(dataset))
    if n <= 0:
        raise ConfigError("the test split is empty (check --limit / --val-limit and the split)")
    idx = list(range(n))
    if dist_ctx is not None and dist_ctx.enabled:
        idx = idx[dist_ctx.rank::dist_ctx.world_size]
    loader = torch.utils.data.DataLoader(IndexedSubset(dataset, idx), batch_size=batch_size, shuffle=False,
                                         num_workers=num_workers, collate_fn=collate_indexed)
    return loader, n


def to_device(batch: dict, device: torch.device, channels_last: bool) -> tuple[Tensor, Tensor]:
    fmt = torch.channels_last if channels_last and device.type == "cpu" else torch.contiguous_format
    rgb = batch["rgb"].to(device, non_blocking=True).contiguous(memory_format=fmt)
    depth = batch["depth"].to(device, non_blocking=True)
    return rgb, depth


# ----------------------------------------------------------------------------- scoring


@dataclass
class Method:
    """One row of the results: a patch (None: the clean image) and a number of PQGD iterations."""

    name: str
    patch: Tensor | None
    iters: int = 0


@dataclass
class MethodScore:
    """One method's sums over the images scored so far (over ranks after :meth:`all_reduce`)."""

    q_sum: float = 0.0
    q_raw_sum: float = 0.0
    n_q: int = 0
    seconds: float = 0.0
    n_images: int = 0
    hits: int = 0
    n_oacc: int = 0
    ring_sum: float = 0.0
    n_ring: int = 0

    def add_q_acc(self, quality: Tensor, mask: Tensor, threshold: float) -> None:
        """Add the per-image Q-ACC (normalised and raw) of the images whose mask is not empty."""
        from ..metrics import q_acc_per_image

        qn = q_acc_per_image(quality, mask, threshold=threshold, quality_norm="minmax")
        qr = q_acc_per_image(quality, mask, threshold=threshold, quality_norm="none")
        ok = ~torch.isnan(qn)
        self.q_sum += float(qn[ok].sum())
        self.q_raw_sum += float(qr[ok].sum())
        self.n_q += int(ok.sum())

    def add_ring(self, quality: Tensor, mask: Tensor, ring_px: int) -> None:
        """Add the highest raw quality in the ``ring_px`` band around each mask (images with a band only)."""
        from ..quality import masked_max, ring_masks

        band = ring_masks(mask, ring_px)
        has = band.flatten(1).any(1)
        self.ring_sum += float(masked_max(quality, band)[has].sum())
        self.n_ring += int(has.sum())

    def add_o_acc(self, maps, width: int, rects: Sequence[Tensor], protocol: str = "exact") -> None:
        """Add the hits of each image's top grasp against its rectangles, decoded and scored by ``protocol``."""
        from ..grasp import decode_grasps
        from ..metrics import grasp_success

        preds = decode_grasps(*maps, width_scale=width / 2, k=1, protocol=protocol)
        self.hits += sum(grasp_success(p[:, :5], r.cpu().numpy(), protocol=protocol) for p, r in zip(preds, rects))
        self.n_oacc += len(rects)

    def all_reduce(self, dist_ctx, device: torch.device) -> None:
        """Replace every sum by its sum over the torchrun ranks."""
        t = torch.tensor([self.q_sum, self.q_raw_sum, self.n_q, self.seconds, self.n_images, self.hits,
                          self.n_oacc, self.ring_sum, self.n_ring], dtype=torch.float64, device=device)
        all_reduce_sum(t, dist_ctx)
        self.q_sum, self.q_raw_sum, self.seconds, self.ring_sum = float(t[0]), float(t[1]), float(t[3]), float(t[7])
        self.n_q, self.n_images, self.hits, self.n_oacc, self.n_ring = (int(t[2]), int(t[4]), int(t[5]), int(t[6]),
                                                                          int(t[8]))

    def row(self) -> dict[str, float]:
        """The method's results row: the means of its sums (nan where nothing was counted)."""
        nan = float("nan")
        return {
            "q_acc": self.q_sum / self.n_q if self.n_q else nan,
            "q_acc_raw": self.q_raw_sum / self.n_q if self.n_q else nan,
            "o_acc": self.hits / self.n_oacc if self.n_oacc else nan,
            "ring_max_q": self.ring_sum / self.n_ring if self.n_ring else nan,
            "seconds_per_image": self.seconds / self.n_images if self.n_images else nan,
            "images": self.n_images,
        }


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_methods(model, methods: Sequence[Method], rgb: Tensor, depth: Tensor, rows, rects, *, pqgd_kw: dict,
                clean_mask: Tensor | None = None, precision: str = "fp32",
                device: torch.device | None = None) -> dict[str, tuple[Any, Tensor, Tensor | None, float]]:
    """Every method on one batch: ``{name: (maps, x, mask, seconds)}``.

    Methods that paste the same patch (the same tensor) share one paste and one
    PQGD run to their largest N: N = k's input is that run's k-th iterate, the
    same tensor a run of k iterations returns, so N = 1, 3, 5 cost five
    iterations instead of nine. ``seconds`` is what the method alone costs: the
    paste, the iterations up to its N, and its own prediction. The network
    passes run at ``precision`` (resolved, :mod:`qfaap.runtime.precision`); the maps come back fp32.
    """
    from ..runtime.precision import network
    from .masks import place_patch
    from .pqgd import pqgd

    device = device or rgb.device

    def predict(x: Tensor) -> tuple[Any, float]:
        _sync(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            maps = network(model, x, depth, precision=precision)
        _sync(device)
        return maps, time.perf_counter() - t0

    groups: dict[int, list[Method]] = {}
    for m in methods:
        groups.setdefault(id(m.patch), []).append(m)
    out: dict[str, tuple[Any, Tensor, Tensor | None, float]] = {}
    for group in groups.values():
        patch = group[0].patch
        if patch is None:
            for m in group:
                maps, dt = predict(rgb)
                out[m.name] = (maps, rgb, clean_mask, dt)
            continue
        _sync(device)
        t0 = time.perf_counter()
        x1, mask = place_patch(rgb, patch, rows, rects)
        _sync(device)
        t_start = time.perf_counter()
        paste_s = t_start - t0
        wanted = {m.iters for m in group}
        iterates: dict[int, tuple[Tensor, float]] = {0: (x1, 0.0)}

        def keep(k: int, x: Tensor) -> None:
            if k in wanted:
                _sync(device)
                iterates[k] = (x, time.perf_counter() - t_start)

        top = max(wanted)
        if top:
            last = pqgd(model, x1, mask, depth, iters=top, precision=precision, on_iter=keep, **pqgd_kw)
            _sync(device)
            # an empty mask runs no iteration: every N is the patched frame itself
            done = time.perf_counter() - t_start
            for k in wanted - iterates.keys():
                iterates[k] = (last, done)
        for m in group:
            x, pqgd_s = iterates[m.iters]
            maps, dt = predict(x)
            out[m.name] = (maps, x, mask, paste_s + pqgd_s + dt)
    return out


@dataclass
class _Pass:
    """The fixed settings of one :func:`score_methods` pass over a loader."""

    model: Any
    table: Any
    methods: Sequence[Method]
    device: torch.device
    channels_last: bool
    pqgd_kw: dict
    threshold: float
    o_acc_for: Sequence[str]
    o_acc_protocol: str
    mask_patch: Tensor | None
    ring_px: int
    precision: str
    keep_examples: int


def _batch_inputs(p: _Pass, batch: dict) -> tuple[Tensor, Tensor, Any, list[Tensor], Tensor | None]:
    """The batch on the device, its rows of the placement table, its rectangles and the clean row's masks."""
    from .masks import place_patch

    rgb, depth = to_device(batch, p.device, p.channels_last)
    rows = p.table.select(batch["index"].to(p.table[0].device))
    rects = [r.to(p.device) for r in batch["rects"]]
    # The clean row is scored inside the same masks the patch would cover.
    ref_patch = next((m.patch for m in p.methods if m.patch is not None), p.mask_patch)
    clean_mask = place_patch(rgb, ref_patch, rows, rects)[1] if ref_patch is not None else None
    return rgb, depth, rows, rects, clean_mask


def _warm_up(p: _Pass, rgb: Tensor, depth: Tensor, rows, rects: list[Tensor], clean_mask: Tensor | None) -> None:
    """An untimed run before the timed ones: the first call of each kernel shape is slow.

    (allocator, oneDNN primitives). One PQGD iteration and one prediction on this batch meet every
    shape the methods use.
    """
    warm = next((m for m in p.methods if m.patch is not None), p.methods[0])
    run_methods(p.model, [Method(warm.name, warm.patch, min(1, max(m.iters for m in p.methods)))], rgb, depth,
                rows, rects, pqgd_kw=p.pqgd_kw, clean_mask=clean_mask, precision=p.precision, device=p.device)


def _accumulate(p: _Pass, s: MethodScore, name: str, maps, mask: Tensor | None, dt: float, rgb: Tensor,
                batch: dict) -> None:
    """Add one method's batch to its sums: time and images, Q-ACC and ring inside the masks, O-ACC if asked."""
    s.seconds += dt
    s.n_images += rgb.shape[0]
    if mask is not None:
        s.add_q_acc(maps.quality, mask, p.threshold)
        if p.ring_px:
            s.add_ring(maps.quality, mask, p.ring_px)
    if name in p.o_acc_for:
        s.add_o_acc(maps, rgb.shape[-1], batch["rects"], p.o_acc_protocol)


def _examples(batch: dict, rgb: Tensor, kept: dict[str, dict], keep: int) -> list[dict]:
    """The first ``keep`` images of the batch with each method's image, quality map and mask."""
    return [{"id": batch["id"][i], "rgb": rgb[i].cpu(),
             **{name: {k: (v[i] if v is not None else None) for k, v in d.items()} for name, d in kept.items()}}
            for i in range(keep)]


def _score_batch(p: _Pass, batch: dict, scores: dict[str, MethodScore], examples: list[dict],
                 warm_up: bool) -> None:
    """Run every method on one batch, add it to ``scores`` and the first images still wanted to ``examples``."""
    rgb, depth, rows, rects, clean_mask = _batch_inputs(p, batch)
    if warm_up:
        _warm_up(p, rgb, depth, rows, rects, clean_mask)
    keep = max(0, min(p.keep_examples - len(examples), rgb.shape[0]))
    kept: dict[str, Any] = {}
    ran = run_methods(p.model, p.methods, rgb, depth, rows, rects, pqgd_kw=p.pqgd_kw, clean_mask=clean_mask,
                      precision=p.precision, device=p.device)
    for m in p.methods:
        maps, x, mask, dt = ran[m.name]
        _accumulate(p, scores[m.name], m.name, maps, mask, dt, rgb, batch)
        if keep:
            kept[m.name] = {"x": x[:keep].detach().cpu(), "quality": maps.quality[:keep].detach().cpu(),
                            "mask": None if mask is None else mask[:keep].cpu()}
    examples.extend(_examples(batch, rgb, kept, keep))


def score_methods(model, loader, table, methods: Sequence[Method], *, device: torch.device,
                  channels_last: bool, pqgd_kw: dict, threshold: float = 0.5, o_acc_for: Sequence[str] = (),
                  timed: bool = False, keep_examples: int = 0, progress: bool = False, ring_px: int = 0,
                  dist_ctx=None, precision: str = "fp32", o_acc_protocol: str = "exact",
                  mask_patch: Tensor | None = None) -> tuple[dict[str, dict], list[dict]]:
    """Score each method over the loader with the fixed placement ``table`` (rows by item index).

    Q-ACC is the mean over images of the per-image fraction of mask pixels
    above ``threshold`` (normalised and raw quality). Methods with the same
    patch share one PQGD run (:func:`run_methods`). With ``timed`` an untimed
    warm-up (one PQGD iteration and one prediction) runs on the first batch and
    each method's time per image covers its paste + PQGD + prediction.
    ``o_acc_for`` names the methods whose top grasp is scored against the
    rectangles (O-ACC), decoded and matched by ``o_acc_protocol``
    (:data:`qfaap.grasp.O_ACC_PROTOCOLS`). When no method pastes a patch,
    ``mask_patch`` (any 3×S×S tensor: only its side matters) places the masks
    the clean row's Q-ACC is taken in. With ``ring_px`` each method also
    gets ``ring_max_q``: the mean over images of the highest raw quality in the
    ``ring_px`` band around the mask (what a touching object keeps; SPEC §13).
    The network runs at ``precision``; Q-ACC and
    O-ACC are computed on fp32 maps. Under torchrun the sums are
    reduced over ranks. Returns per-method rows and, for the first
    ``keep_examples`` images, the images, masks and quality maps.
    """
    p = _Pass(model=model, table=table, methods=methods, device=device, channels_last=channels_last,
              pqgd_kw=pqgd_kw, threshold=threshold, o_acc_for=o_acc_for, o_acc_protocol=o_acc_protocol,
              mask_patch=mask_patch, ring_px=ring_px, precision=precision, keep_examples=keep_examples)
    scores = {m.name: MethodScore() for m in methods}
    examples: list[dict] = []
    iterator = loader
    if progress:
        from tqdm import tqdm

        iterator = tqdm(loader, desc="eval", leave=False, dynamic_ncols=True)
    for i, batch in enumerate(iterator):
        _score_batch(p, batch, scores, examples, warm_up=timed and i == 0)
    if dist_ctx is not None and dist_ctx.enabled:
        for s in scores.values():
            s.all_reduce(dist_ctx, device)
    return {name: s.row() for name, s in scores.items()}, examples
