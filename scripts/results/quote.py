#!/usr/bin/env python3
"""Copy tables from the results files into the pages that quote them (README.md, docs/*.md).

A quoting page marks each place with a pair of comments::

    <!-- quote docs/results/grconvnet/nd_acc.md nd-acc-summary -->
    ...replaced...
    <!-- /quote -->

and this script puts there the table of that name from that results file (whose tables follow a
``<!-- table: NAME -->`` line, as ``qfaap trials-report`` and ``scripts/real_cornell.py`` write them; the
first of that name). ``scripts/results/regenerate.sh`` runs it last, so every quoted figure is one of a
results file, and the results files come from committed logs.

    python scripts/results/quote.py README.md docs/sim-trials.md
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from qfaap.fileio import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
QUOTE = re.compile(r"(<!-- quote (\S+) (\S+) -->\n)(.*?)(<!-- /quote -->)", re.S)


def table_block(results: Path, name: str) -> str:
    """The Markdown of the table ``name`` in ``results``: from its marker up to the next marker or the end."""
    text = results.read_text()
    start = text.find(f"<!-- table: {name} -->\n")
    if start < 0:
        raise SystemExit(f"error: {results} has no table {name!r}")
    start = text.index("\n", start) + 1
    end = text.find("<!-- table: ", start)
    return text[start:end if end >= 0 else len(text)].rstrip("\n") + "\n"


def quote(page: Path) -> bool:
    """Refresh every quote in ``page``; returns whether the page changed."""
    text = page.read_text()

    def refresh(m: re.Match) -> str:
        return m.group(1) + table_block(ROOT / m.group(2), m.group(3)) + m.group(5)

    new = QUOTE.sub(refresh, text)
    if new != text:
        atomic_write_text(page, new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    pages = [Path(p) for p in (argv if argv is not None else sys.argv[1:])]
    for page in pages:
        changed = quote(page)
        print(f"{page}: {'updated' if changed else 'unchanged'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
