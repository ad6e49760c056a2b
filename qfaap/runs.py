"""Run folders: one folder per run holding its resolved config, metrics and artefacts."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping

from .config import config_to_yaml
from .errors import ConfigError
from .fileio import atomic_write_text, read_csv, write_csv


def make_run_dir(out: str | Path | None, default_parent: str, name: str) -> Path:
    """``out`` if given, else ``runs/<default_parent>/<name>-<timestamp>``; created if missing."""
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / default_parent / f"{name}-{stamp}"
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create run folder {out}: {exc.strerror}") from None
    return out


def save_resolved_config(run_dir: Path, cfg: Any) -> Path:
    return atomic_write_text(run_dir / "config.yaml", config_to_yaml(cfg))


class MetricsLog:
    """``metrics.csv`` of a run: rows appended by rewriting the file atomically.

    Rewriting keeps the file valid at every instant; the files are small (one
    row per epoch), so the cost does not matter.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = list(read_csv(self.path))

    def append(self, row: Mapping[str, Any]) -> None:
        self.rows.append(dict(row))
        write_csv(self.path, self.rows)

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` rows (a resumed run drops rows newer than its checkpoint)."""
        if len(self.rows) > n:
            self.rows = self.rows[:n]
            write_csv(self.path, self.rows)
