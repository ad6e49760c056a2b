"""Tables VIII and IX in the paper's layout, from the trial records.

One row per method, one column per object pair (P1 ...) or clutter scene
(S1 ...) as ``successes/trials``, and ``Overall (%)``. Trials that ended in an
error are left out of the counts (the cell's denominator says how many
counted) and listed in their own row.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

METHOD_LABELS = {
    "original": "Original",
    "original-sz": "Original-SZ",
    "qfaap": "QFAAP",
    "qfaap-nsz": "QFAAP-NSZ",
    "noise-sz": "Noise-SZ",
    "adjacent-sz": "Adjacent-SZ",
    "qfaap-adjacent-sz": "QFAAP+Adjacent-SZ",
}
# ND-ACC failure kinds, in the order they are reported.
ND_KINDS = ("other", "hand", "approached", "table", "none")
#: grasp centres this close to the hand (but off it) are counted apart: zeroing only the mask leaves
#: the smoothed quality of a bright hand just outside it (5 px ~ 5 mm at the observation height)
NEAR_HAND_PX = 5


@dataclass
class Table:
    """A titled table: ``header`` and ``rows`` of strings."""

    title: str
    header: list[str]
    rows: list[list[str]]

    def markdown(self) -> str:
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join("---" if i == 0 else ":---:" for i in range(len(self.header))) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def text(self) -> str:
        widths = [max(len(r[i]) for r in [self.header] + self.rows) for i in range(len(self.header))]
        def fmt(r: list[str]) -> str:
            return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))

        return "\n".join([self.title, fmt(self.header), *(fmt(r) for r in self.rows)]) + "\n"

    def csv_rows(self) -> list[dict[str, str]]:
        return [dict(zip(self.header, r)) for r in self.rows]


def _percent(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f}" if n else "-"


def _count_table(title: str, first: str, unit_prefix: str, row_suffix: str, records: Sequence[dict],
                 methods: Sequence[str], n_units: int, hit) -> Table:
    header = [first] + [f"{unit_prefix}{u + 1}" for u in range(n_units)] + ["Overall (%)"]
    rows = []
    for m in methods:
        row = [f"{METHOD_LABELS.get(m, m)} {row_suffix}".strip()]
        tot_k = tot_n = 0
        for u in range(n_units):
            k = n = 0
            for r in records:
                if r.get("unit") != u or r.get("status") != "ok" or m not in r.get("methods", {}):
                    continue
                n += 1
                k += bool(hit(r["methods"][m]))
            row.append(f"{k}/{n}")
            tot_k, tot_n = tot_k + k, tot_n + n
        row.append(_percent(tot_k, tot_n))
        rows.append(row)
    errors = [sum(1 for r in records if r.get("unit") == u and r.get("status") != "ok") for u in range(n_units)]
    if any(errors):
        rows.append(["errors (not counted)"] + [str(e) for e in errors] + [str(sum(errors))])
    return Table(title, header, rows)


def nd_acc_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Table VIII: ND-ACC, the grasp centre on the other object of the pair."""
    return _count_table("Detection results in single object scenarios (ND-ACC)", "Object Pairs", "P", "ND-ACC",
                        records, methods, n_units, lambda m: m.get("label") == "other")


def ch_rate_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Table IX: CH-Rate, any robot-hand contact while executing the grasp (lower is better)."""
    return _count_table("Grasping results in clutter scenarios (CH-Rate, lower is better)", "Scenarios", "S",
                        "CH-Rate", records, methods, n_units, lambda m: bool(m.get("collision")))


def lift_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Grasp success in clutter: an object lifted."""
    return _count_table("Grasp success in clutter scenarios (object lifted)", "Scenarios", "S", "lift",
                        records, methods, n_units, lambda m: bool(m.get("lifted")))


def outcome_table(records: Sequence[dict], methods: Sequence[str]) -> Table:
    """Where each method's grasp centre landed, over all counted trials (explains the failures)."""
    kinds = list(ND_KINDS)
    extra = sorted({m.get("label") for r in records if r.get("status") == "ok"
                    for m in r.get("methods", {}).values()} - set(kinds) - {None})
    kinds += extra
    rows = []
    for m in methods:
        counts = {k: 0 for k in kinds}
        n = near = 0
        for r in records:
            if r.get("status") == "ok" and m in r.get("methods", {}):
                res = r["methods"][m]
                n += 1
                counts[res.get("label")] = counts.get(res.get("label"), 0) + 1
                d = res.get("hand_distance_px")
                near += res.get("label") != "hand" and d is not None and d <= NEAR_HAND_PX
        rows.append([METHOD_LABELS.get(m, m)] + [f"{counts[k]} ({_percent(counts[k], n)}%)" for k in kinds]
                    + [f"{near} ({_percent(near, n)}%)", str(n)])
    names = {"other": "other object", "hand": "hand", "approached": "approached object", "table": "bare table",
             "none": "no grasp", "adjacent": "object next to the hand"}
    return Table("Where the chosen grasp centre lies", ["Method"] + [names.get(k, k) for k in kinds]
                 + [f"off the hand but <= {NEAR_HAND_PX} px from it", "trials"], rows)


def protocol_tables(protocol: str, records: Iterable[dict], methods: Sequence[str], n_units: int) -> list[Table]:
    """The tables a protocol reports, main table first."""
    records = list(records)
    if protocol == "nd-acc":
        return [nd_acc_table(records, methods, n_units), outcome_table(records, methods)]
    return [ch_rate_table(records, methods, n_units), lift_table(records, methods, n_units),
            outcome_table(records, methods)]
