"""Figures drawn with OpenCV and numpy (no matplotlib): Fig. 4 line plots, Fig. 8 heatmaps, Fig. 5–7 overlays.

Every function returns an H×W×3 uint8 RGB array; the caller writes it
(``qfaap.fileio.atomic_imwrite``).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
# Fig. 4: AQP in blue, AQP&PQGD in purple; further series after them.
PALETTE = [(31, 119, 180), (148, 103, 189), (255, 127, 14), (44, 160, 44), (214, 39, 40), (140, 86, 75)]


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45, color=(0, 0, 0),
          thickness: int = 1, anchor: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(text, FONT, scale, thickness)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, text, (int(x), int(y + h // 2)), FONT, scale, color, thickness, cv2.LINE_AA)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not math.isfinite(lo) or not math.isfinite(hi) or hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=raw)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step + 1e-9) + 1)]


def line_plot(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *, title: str = "",
              xlabel: str = "", ylabel: str = "", size: tuple[int, int] = (480, 720),
              y_range: tuple[float, float] | None = None, mark_max: bool = True) -> np.ndarray:
    """Lines with markers; the maximum of each series marked by a filled dot and its value."""
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 40, 55
    xs_all = [x for xs, ys in series.values() for x, y in zip(xs, ys) if math.isfinite(y)]
    ys_all = [y for xs, ys in series.values() for y in ys if math.isfinite(y)]
    if not xs_all:
        _text(img, title or "no data", (w // 2, h // 2), 0.6, anchor="center")
        return img
    x0, x1 = min(xs_all), max(xs_all)
    if x1 == x0:
        x0, x1 = x0 - 1, x1 + 1
    y0, y1 = y_range if y_range else (min(ys_all), max(ys_all))
    if y1 == y0:
        y0, y1 = y0 - 0.5, y1 + 0.5
    if not y_range:  # headroom for the max labels and the legend
        pad = 0.1 * (y1 - y0)
        y0, y1 = y0 - pad, y1 + pad

    def px(x: float, y: float) -> tuple[int, int]:
        return (int(round(left + (x - x0) / (x1 - x0) * (w - left - right))),
                int(round(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom))))

    for t in _nice_ticks(y0, y1):
        p = px(x0, t)
        cv2.line(img, (left, p[1]), (w - right, p[1]), (230, 230, 230), 1)
        _text(img, f"{t:g}", (left - 6, p[1]), 0.4, anchor="right")
    for t in _nice_ticks(x0, x1, 8):
        p = px(t, y0)
        cv2.line(img, (p[0], h - bottom), (p[0], h - bottom + 4), (0, 0, 0), 1)
        _text(img, f"{t:g}", (p[0], h - bottom + 14), 0.4, anchor="center")
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for i, (name, (xs, ys)) in enumerate(series.items()):
        color = PALETTE[i % len(PALETTE)]
        pts = [px(x, y) for x, y in zip(xs, ys) if math.isfinite(y)]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, color, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 2, color, -1, cv2.LINE_AA)
        finite = [(x, y) for x, y in zip(xs, ys) if math.isfinite(y)]
        if mark_max and finite:
            bx, by = max(finite, key=lambda t: t[1])
            p = px(bx, by)
            cv2.circle(img, p, 6, color, -1, cv2.LINE_AA)
            _text(img, f"{by:.3g}", (p[0], p[1] - 14), 0.4, color, anchor="center")
        ly = h - bottom - 12 - 18 * (len(series) - 1 - i)
        cv2.line(img, (w - right - 150, ly), (w - right - 125, ly), color, 3)
        _text(img, name, (w - right - 118, ly), 0.45)
    _text(img, title, (w // 2, 18), 0.55, anchor="center")
    _text(img, xlabel, ((left + w - right) // 2, h - 18), 0.45, anchor="center")
    lab = np.full((20, h), 255, np.uint8)
    _text(lab, ylabel, (h // 2, 9), 0.45, 0, anchor="center")
    img[:, 2:22] = np.minimum(img[:, 2:22], np.rot90(lab)[:, :, None])
    return img


def qacc_epochs_plot(rows: Sequence[Mapping], *, raw: bool = False, size: tuple[int, int] = (480, 720)) -> np.ndarray:
    """Fig. 4: Q-ACC (%) per epoch of AQP and AQP&PQGD from an optimize-aqp ``metrics.csv``."""
    def col(name: str) -> list[float]:
        out = []
        for r in rows:
            try:
                out.append(100.0 * float(r.get(name, "nan")))
            except (TypeError, ValueError):
                out.append(float("nan"))
        return out

    epochs = [float(r["epoch"]) for r in rows]
    suffix = "_raw" if raw else ""
    series = {"AQP": (epochs, col("q_acc" + suffix)), "AQP&PQGD": (epochs, col("q_acc_pqgd" + suffix))}
    name = "Q-ACC-raw" if raw else "Q-ACC"
    return line_plot(series, title=f"{name} per epoch", xlabel="epoch", ylabel=f"{name} (%)", size=size)


def heatmap(values: np.ndarray, row_labels: Sequence[str], col_labels: Sequence[str], *, title: str = "",
            cell: tuple[int, int] = (34, 56), fmt: str = "{:.1f}") -> np.ndarray:
    """Fig. 8: a value grid coloured with a perceptual colormap; each row's maximum printed in white."""
    values = np.asarray(values, dtype=np.float64)
    rows, cols = values.shape
    ch, cw = cell
    left = 12 + max((cv2.getTextSize(s, FONT, 0.45, 1)[0][0] for s in row_labels), default=0)
    top, bottom = 34, 30
    title_w = cv2.getTextSize(title, FONT, 0.5, 1)[0][0] + 20
    img = np.full((top + rows * ch + bottom, max(left + cols * cw + 12, title_w), 3), 255, np.uint8)
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    norm = np.zeros_like(values) if hi <= lo else (values - lo) / (hi - lo)
    colors = cv2.applyColorMap((np.nan_to_num(norm) * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    colors = colors[..., ::-1]  # BGR → RGB
    for r in range(rows):
        best = int(np.nanargmax(values[r])) if np.isfinite(values[r]).any() else -1
        for c in range(cols):
            x, y = left + c * cw, top + r * ch
            col = (200, 200, 200) if not np.isfinite(values[r, c]) else tuple(int(v) for v in colors[r, c])
            cv2.rectangle(img, (x, y), (x + cw - 1, y + ch - 1), col, -1)
            if np.isfinite(values[r, c]):
                # the row maximum in bold white on a dark frame; others in black or white for contrast
                is_best = c == best
                dark = 0.299 * col[0] + 0.587 * col[1] + 0.114 * col[2] < 140
                if is_best:
                    cv2.rectangle(img, (x + 1, y + 1), (x + cw - 2, y + ch - 2), (0, 0, 0), 2)
                txt_col = (255, 255, 255) if (is_best or dark) else (0, 0, 0)
                _text(img, fmt.format(values[r, c]), (x + cw // 2, y + ch // 2), 0.42, txt_col,
                      2 if is_best else 1, anchor="center")
        _text(img, row_labels[r], (left - 6, top + r * ch + ch // 2), 0.45, anchor="right")
    for c, lab in enumerate(col_labels):
        _text(img, str(lab), (left + c * cw + cw // 2, top + rows * ch + 12), 0.42, anchor="center")
    _text(img, title, (img.shape[1] // 2, 14), 0.5, anchor="center")
    return img


def _to_hwc_uint8(rgb) -> np.ndarray:
    a = np.asarray(rgb, dtype=np.float32)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, -1)
    return (np.clip(a, 0, 1) * 255).round().astype(np.uint8)


def quality_image(quality, *, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """A quality map as a jet-coloured RGB image (range ``lo``..``hi``, default its own), argmax ringed."""
    q = np.asarray(quality, dtype=np.float32).squeeze()
    lo = float(q.min()) if lo is None else lo
    hi = float(q.max()) if hi is None else hi
    n = np.zeros_like(q) if hi <= lo else np.clip((q - lo) / (hi - lo), 0, 1)
    img = np.ascontiguousarray(cv2.applyColorMap((n * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1])
    r, c = np.unravel_index(int(np.argmax(q)), q.shape)
    cv2.circle(img, (int(c), int(r)), max(3, q.shape[0] // 40), (255, 255, 255), 2, cv2.LINE_AA)
    cv2.circle(img, (int(c), int(r)), 2, (255, 140, 0), -1)
    return img


def outline(img: np.ndarray, mask, color=(0, 255, 0)) -> np.ndarray:
    """``img`` with the contour of a boolean mask drawn on it."""
    m = np.asarray(mask, dtype=np.uint8).squeeze()
    out = np.ascontiguousarray(img.copy())
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, color, 1)
    return out


def overlay_grid(columns: Sequence[str], rows: Sequence[Sequence[np.ndarray]], *, tile: int = 160) -> np.ndarray:
    """Images in a labelled grid: ``rows[i][j]`` under the header ``columns[j]``."""
    header = 24
    grid = np.full((header + len(rows) * (tile + 4), len(columns) * (tile + 4), 3), 255, np.uint8)
    for j, name in enumerate(columns):
        _text(grid, name, (j * (tile + 4) + tile // 2, header // 2), 0.45, anchor="center")
    for i, row in enumerate(rows):
        for j, im in enumerate(row):
            y, x = header + i * (tile + 4), j * (tile + 4)
            grid[y:y + tile, x:x + tile] = cv2.resize(im, (tile, tile), interpolation=cv2.INTER_NEAREST)
    return grid


def pqgd_overlays(examples: Sequence[Mapping], before: str = "aqp", after: str = "aqp_pqgd", *,
                  tile: int = 160) -> np.ndarray:
    """Fig. 5–7: image | patch location | quality before PQGD | quality after PQGD, one row per example.

    Each example (from the evaluation pass) holds ``rgb`` and per method
    ``x`` (the network input), ``quality`` and ``mask``. Both quality maps of
    a row share one colour scale, so the change PQGD makes is visible.
    """
    rows = []
    for ex in examples:
        b, a = ex[before], ex.get(after, ex[before])
        qb, qa = np.asarray(b["quality"]).squeeze(), np.asarray(a["quality"]).squeeze()
        lo, hi = float(min(qb.min(), qa.min())), float(max(qb.max(), qa.max()))
        mask = np.asarray(b["mask"]).squeeze()
        rows.append([
            _to_hwc_uint8(ex["rgb"]),
            outline(_to_hwc_uint8(b["x"]), mask),
            outline(quality_image(qb, lo=lo, hi=hi), mask, (255, 255, 255)),
            outline(quality_image(qa, lo=lo, hi=hi), mask, (255, 255, 255)),
        ])
    return overlay_grid(["image", "patch location", "quality: AQP", "quality: AQP&PQGD"], rows, tile=tile)
