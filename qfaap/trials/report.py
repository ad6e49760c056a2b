"""The trials report: one or more sim-trials runs as tables with Wilson intervals and paired McNemar tests.

``build_report([load_run(dir), ...])`` gives a :class:`Report` holding

* a table of the runs (protocol, seed, trials, errors, policy settings, the
  checkpoint's and patch's hashes);
* per metric (ND-ACC; CH-Rate and lift), the runs side by side: one row per
  run, one column per method, ``rate % [Wilson 95 %] (k/n)``;
* the same rates in long form with n, errors and not-executed counts;
* for each pair of methods on the same trials (every pair within a run, the
  same method across runs) the trials where one did better, where the other
  did, and the exact two-sided McNemar p-value;
* with a baseline (``METHOD`` or ``RUN:METHOD``), every other column of every
  run tested against it on the common trials;
* each run's tables in the paper's layout (:mod:`qfaap.trials.tables`), the
  median qualities that explain them (on the hand, the approached and the
  other objects), and, where recorded, each method's own seconds and what the
  safeguards did (:func:`safeguards_table`).

Trials pair only when they are the same trial: the same key
(protocol/unit/trial), seed and object set. :meth:`Report.write` puts
``report.md``, ``report.json`` and one CSV per table into a folder.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Callable, Collection, Sequence

from ..policy.methods import method_label
from .stats import format_p, median, paired_comparison, wilson_interval
from .store import TrialsError, TrialStore, json_safe
from .tables import (NOT_EXECUTED_CAUSES, SAFE_GRIPPER_MM, Table, collision_event, has_free_object, interval,
                     lift_event, nd_success, not_executed_cause, percent, protocol_tables, safe_outcome, useful_outcome)


@dataclass(frozen=True)
class Metric:
    """A rate the report gives: per method-trial ``event`` True/False, or None where the trial does not count.

    ``event`` reads the method's entry of a record; a metric that needs the
    whole trial (the hand's truth) gives ``trial_event(method entry, record)``
    instead.
    """

    name: str
    title: str
    event: Callable[[dict], bool | None] | None
    event_is_good: bool
    executed_only: bool = False
    trial_event: Callable[[dict, dict], bool | None] | None = None

    def judge(self, res: dict, rec: dict) -> bool | None:
        """The event of method entry ``res`` in trial record ``rec``."""
        return self.trial_event(res, rec) if self.trial_event is not None else self.event(res)


METRICS: dict[str, tuple[Metric, ...]] = {
    "nd-acc": (Metric("nd-acc", "ND-ACC (grasp on the other object, higher is better)", nd_success, True),),
    "ch-rate": (Metric("ch-rate", "CH-Rate (collisions with the hand over executed grasps, lower is better)",
                       collision_event, False, True),
                Metric("lift", "Lift (an object lifted over executed grasps, higher is better)", lift_event, True,
                       True)),
}


@dataclass
class RunData:
    """One run's records and what identifies it."""

    name: str
    protocol: str
    methods: list[str]
    records: list[dict]
    n_units: int
    settings: dict = field(default_factory=dict)   # run.json of a sim-trials run (policy, hashes, seed)
    path: str | None = None


def _protocol_of(rec: dict) -> str | None:
    return rec.get("protocol") or (str(rec.get("key", "")).split("/")[0] or None)


def run_from_records(name: str, records: Sequence[dict], *, protocol: str | None = None,
                     methods: Sequence[str] | None = None, n_units: int | None = None,
                     settings: dict | None = None, path: str | None = None) -> RunData:
    """A :class:`RunData` from records; what is not given is read from them (methods in order of appearance)."""
    records = list(records)
    protocols = {_protocol_of(r) for r in records} - {None}
    if protocol is None:
        if len(protocols) != 1:
            raise TrialsError(f"run {name}: cannot tell the protocol from its records "
                              f"({', '.join(sorted(protocols)) or 'none'})")
        protocol = protocols.pop()
    elif protocols - {protocol}:
        raise TrialsError(f"run {name}: records of protocol {', '.join(sorted(protocols - {protocol}))} "
                          f"in a {protocol} run")
    if protocol not in METRICS:
        raise TrialsError(f"run {name}: unknown protocol {protocol!r}; use {' or '.join(METRICS)}")
    if methods is None:
        seen: dict[str, None] = {}
        for r in records:
            for m in r.get("methods", {}):
                seen.setdefault(m, None)
        methods = list(seen)
    if n_units is None:
        n_units = 1 + max((int(r["unit"]) for r in records if r.get("unit") is not None), default=-1)
    return RunData(name, protocol, list(methods), records, int(n_units), dict(settings or {}), path)


def load_run(path: str | Path, name: str | None = None, *, keys: Collection[str] | None = None,
             n_units: int | None = None) -> RunData:
    """A run folder with ``trials.jsonl`` (and ``run.json`` when sim-trials wrote it).

    ``keys`` keeps only those trials (a run's current task list); ``n_units``
    sets the table's pairs / scenes (default: as many as the records reach).
    """
    folder = Path(path)
    log = folder / "trials.jsonl" if folder.is_dir() else folder
    if folder.is_dir() and not log.is_file() and (folder / "trials.jsonl.gz").is_file():
        log = folder / "trials.jsonl.gz"   # a published run: the log kept compressed
    if not log.is_file():
        raise TrialsError(f"no trial log at {log} (expected RUN_DIR/trials.jsonl or trials.jsonl.gz)")
    records = TrialStore(log, repair=False).records()   # a report only reads; it never cuts a torn line
    if keys is not None:
        records = [r for r in records if r["key"] in keys]
    if not records:
        raise TrialsError(f"{log} holds no trials")
    settings: dict = {}
    meta = log.parent / "run.json"
    if meta.is_file():
        try:
            settings = json.loads(meta.read_text())
        except json.JSONDecodeError:
            raise TrialsError(f"{meta} is not valid JSON") from None
    methods = settings.get("methods") if isinstance(settings.get("methods"), list) else None
    return run_from_records(name or log.parent.name, records, protocol=settings.get("protocol"), methods=methods,
                            n_units=n_units, settings=settings, path=str(log.parent))


def _in_split(free: bool | None) -> Callable[[dict, dict], bool | None]:
    """``safe_outcome`` over the trials that have a free object (``free`` True) or have none (False)."""
    def event(res: dict, rec: dict) -> bool | None:
        return safe_outcome(res, rec) if has_free_object(rec) is free else None
    return event


def _useful_free(res: dict, rec: dict) -> bool | None:
    return useful_outcome(res, rec) if has_free_object(rec) else None


#: the safety rates (:func:`~qfaap.trials.tables.safe_outcome`, the simulator's 3D truth), per protocol
SAFETY_METRICS: dict[str, tuple[Metric, ...]] = {
    "nd-acc": (Metric("safe-free", "Safe, trials with a free object (higher is better)", None, True,
                      trial_event=_in_split(True)),
               Metric("safe-touching", "Safe, trials without a free object (higher is better)", None, True,
                      trial_event=_in_split(False)),
               Metric("useful-free", "Useful: the grasp on the free object (higher is better)", None, True,
                      trial_event=_useful_free)),
    "ch-rate": (Metric("safe", "Safe (higher is better)", None, True, trial_event=safe_outcome),),
}


# ----------------------------------------------------------------------------- the numbers

def trial_identity(rec: dict) -> tuple:
    """What makes two records the same trial: key, seed and object set."""
    return str(rec.get("key")), rec.get("seed"), tuple(rec.get("objects") or ())


def outcomes(run: RunData, method: str, metric: Metric) -> dict[tuple, bool | None]:
    """``{trial identity: event}`` over the run's ok records holding ``method`` (None: not counted)."""
    return {trial_identity(r): metric.judge(r["methods"][method], r) for r in run.records
            if r.get("status") == "ok" and method in r.get("methods", {})}


def rate_entry(run: RunData, method: str, metric: Metric) -> dict:
    """k, n, rate, Wilson 95 % interval, errors and not-executed counts of one method in one run."""
    recs = [r for r in run.records if r.get("status") == "ok" and method in r.get("methods", {})]
    res = [r["methods"][method] for r in recs]
    events = [metric.judge(x, r) for x, r in zip(res, recs)]
    k = sum(1 for e in events if e)
    n = sum(1 for e in events if e is not None)
    lo, hi = wilson_interval(k, n)
    entry = {"run": run.name, "method": method, "metric": metric.name, "k": k, "n": n,
             "rate": k / n if n else math.nan, "ci95": [lo, hi], "trials": len(res),
             "errors": sum(1 for r in run.records if r.get("status") != "ok")}
    if metric.executed_only:
        causes = [not_executed_cause(x) for x in res]
        entry["not_executed"] = {c: causes.count(c) for c in NOT_EXECUTED_CAUSES}
    return entry


def comparisons(runs: Sequence[RunData], metric: Metric, baseline: tuple[RunData, str] | None = None,
                metrics: dict[str, tuple[Metric, ...]] = METRICS) -> list[dict]:
    """Paired tests: every pair of methods within a run, each method between runs on their common trials, and,
    with a ``baseline`` (run, method), every other column against it (``metrics``: the protocols' metrics
    ``metric`` is one of)."""
    cols = [(run, m) for run in runs if metric in metrics[run.protocol] for m in run.methods]
    pairs = [(a, b) for a, b in combinations(cols, 2) if a[0] is b[0]]
    pairs += [(a, b) for a, b in combinations(cols, 2) if a[0] is not b[0] and a[1] == b[1]]
    if baseline is not None and baseline in cols:
        have = {(id(a[0]), a[1], id(b[0]), b[1]) for a, b in pairs}
        for c in cols:
            if c != baseline and (id(baseline[0]), baseline[1], id(c[0]), c[1]) not in have \
                    and (id(c[0]), c[1], id(baseline[0]), baseline[1]) not in have:
                pairs.append((baseline, c))
    out = []
    for (ra, ma), (rb, mb) in pairs:
        p = paired_comparison(outcomes(ra, ma, metric), outcomes(rb, mb, metric), event_is_good=metric.event_is_good)
        if p.n == 0 and ra is not rb:
            continue   # runs over other trials: nothing to pair
        out.append({"metric": metric.name, "a": {"run": ra.name, "method": ma}, "b": {"run": rb.name, "method": mb},
                    **p.to_dict()})
    return out


# ----------------------------------------------------------------------------- the report

@dataclass
class Report:
    """The report's tables (in order) and the same numbers as plain data."""

    title: str
    notes: list[str]
    tables: list[Table]
    data: dict

    def markdown(self) -> str:
        """The report as Markdown; each table follows a ``<!-- table: NAME -->`` line, so that another page can
        quote it (``scripts/results/quote.py``)."""
        head = [f"# {self.title}", ""] + [f"{n}\n" for n in self.notes]
        return "\n".join(head + [f"<!-- table: {t.name} -->\n{t.markdown()}" for t in self.tables])

    def text(self) -> str:
        return "\n".join([self.title, *self.notes, ""] + [t.text() for t in self.tables])

    def write(self, out: str | Path) -> list[Path]:
        """``report.md``, ``report.json`` and ``<table>.csv`` for each table into ``out``; returns the paths."""
        from ..fileio import atomic_write_text, write_csv

        out = Path(out)
        paths = [atomic_write_text(out / "report.md", self.markdown()),
                 atomic_write_text(out / "report.json",
                                   json.dumps(json_safe(self.data), indent=1, allow_nan=False) + "\n")]
        for t in self.tables:
            paths.append(write_csv(out / f"{t.name}.csv", t.csv_rows()))
        return paths


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-").lower() or "run"


def _unique_names(runs: Sequence[RunData]) -> None:
    """Runs that share a folder name get their parent's name in front (then a number) so columns stay apart."""
    seen: dict[str, int] = {}
    for run in runs:
        seen[run.name] = seen.get(run.name, 0) + 1
    for run in runs:
        if seen[run.name] > 1 and run.path:
            run.name = f"{Path(run.path).parent.name}/{run.name}"
    used: set[str] = set()
    for i, run in enumerate(runs):
        if run.name in used:
            run.name = f"{run.name}#{i + 1}"
        used.add(run.name)


def _short(h) -> str:
    return str(h)[:10] if h else "-"


def runs_table(runs: Sequence[RunData]) -> Table:
    rows = []
    for run in runs:
        ok = sum(1 for r in run.records if r.get("status") == "ok")
        pol = run.settings.get("policy", {}) if isinstance(run.settings.get("policy"), dict) else {}
        seeds = sorted({r.get("seed") for r in run.records if r.get("seed") is not None})
        rows.append([run.name, run.protocol, ",".join(str(s) for s in seeds) or "-", str(run.n_units),
                     str(len(run.records)), str(ok), str(len(run.records) - ok),
                     ", ".join(method_label(m) for m in run.methods),
                     str(pol.get("safety_margin_px", "-")), str(pol.get("pqgd_iters", "-")),
                     _short(run.settings.get("checkpoint_sha256")), _short(run.settings.get("patch_sha256"))])
    return Table("Runs", ["Run", "protocol", "seed", "pairs / scenes", "trials", "counted", "errors", "methods",
                          "safety margin (px)", "PQGD N", "checkpoint sha256", "patch sha256"], rows, name="runs")


def side_by_side_table(runs: Sequence[RunData], metric: Metric, rates: list[dict]) -> Table:
    methods: list[str] = []
    for run in runs:
        methods += [m for m in run.methods if m not in methods]
    by = {(e["run"], e["method"]): e for e in rates if e["metric"] == metric.name}
    rows = []
    for run in runs:
        row = [run.name]
        for m in methods:
            e = by.get((run.name, m))
            row.append("-" if e is None else
                       f"{percent(e['k'], e['n'])} % [{interval(e['k'], e['n'])}] ({e['k']}/{e['n']})")
        rows.append(row)
    return Table(f"{metric.title}: % [Wilson 95 % interval] (k/n)", ["Run"] + [method_label(m) for m in methods],
                 rows, "" if not metric.executed_only else "n counts executed grasps only (see 'not executed').",
                 name=f"{metric.name}-summary")


def rates_table(rates: list[dict], metric: Metric) -> Table:
    header = ["Run", "Method", "k/n", "%", "95 % CI (%)", "trials", "errors"]
    if metric.executed_only:
        header += ["not executed"] + [f"not executed: {c}" for c in NOT_EXECUTED_CAUSES]
    rows = []
    for e in rates:
        if e["metric"] != metric.name:
            continue
        row = [e["run"], method_label(e["method"]), f"{e['k']}/{e['n']}", percent(e["k"], e["n"]),
               interval(e["k"], e["n"]), str(e["trials"]), str(e["errors"])]
        if metric.executed_only:
            ne = e["not_executed"]
            row += [str(sum(ne.values()))] + [str(ne[c]) for c in NOT_EXECUTED_CAUSES]
        rows.append(row)
    return Table(f"{metric.title}: rates", header, rows, name=f"{metric.name}-rates")


def comparisons_table(comps: list[dict], metric: Metric, several_runs: bool) -> Table:
    def col(x: dict) -> str:
        return f"{x['run']}: {method_label(x['method'])}" if several_runs else method_label(x["method"])

    good = "did well" if metric.event_is_good else "avoided it"
    rows = [[col(c["a"]), col(c["b"]), str(c["n"]), str(c["a_better"]), str(c["b_better"]), format_p(c["p_value"])]
            for c in comps if c["metric"] == metric.name]
    what = {"nd-acc": "grasped the other object", "ch-rate": "avoided the hand", "lift": "lifted an object"}
    return Table(f"{metric.title}: paired comparisons on the same trials",
                 ["A", "B", "paired trials", "A better", "B better", "McNemar p (exact, two-sided)"], rows,
                 f"'A better': trials where A {what.get(metric.name, good)} and B did not. Trials pair when they "
                 "are the same trial (key, seed, objects) and count for both methods.",
                 name=f"{metric.name}-paired")


#: per-method record fields whose medians the report gives: (field, column)
QUALITY_FIELDS = (("hand_q_max", "best quality on the hand (before zeroing)"),
                  ("q_approached", "best quality on the approached object"),
                  ("q_other", "best quality on another object"),
                  ("hand_distance_px", "grasp centre to hand (px)"))


def quality_table(run: RunData) -> Table:
    """Medians over the counted trials of what explains the outcomes: the qualities each method saw."""
    rows = []
    for m in run.methods:
        res = [r["methods"][m] for r in run.records if r.get("status") == "ok" and m in r.get("methods", {})]
        cells = []
        for key, _ in QUALITY_FIELDS:
            vals = [float(x[key]) for x in res if isinstance(x.get(key), (int, float)) and math.isfinite(x[key])]
            med = median(vals)
            cells.append("-" if math.isnan(med) else f"{med:.3f}" if key != "hand_distance_px" else f"{med:.1f}")
        rows.append([method_label(m)] + cells + [str(len(res))])
    margins = [float(r["margin_original"]) for r in run.records if r.get("status") == "ok"
               and isinstance(r.get("margin_original"), (int, float)) and math.isfinite(r["margin_original"])]
    note = "Medians over the counted trials: on the hand, the smoothed quality before zeroing; on the objects, " \
           "the largest value of the map the method's argmax saw."
    if margins:
        note += f" Approached minus best other object under Original, with the hand: median {median(margins):+.3f}."
    return Table("Median qualities", ["Method"] + [c for _, c in QUALITY_FIELDS] + ["trials"], rows, note,
                 name="qualities")


def safeguards_table(run: RunData) -> Table | None:
    """Seconds per frame and what the safeguards did, per method (None for runs that recorded neither).

    Seconds are the median of ``timing.decide_seconds``: a method's own work
    after the frame's shared batched forward pass (its zeroing, top-K and
    clearance; the growth from the hand for the adjacent-sz methods). The
    whole frame is ``timing.policy``; a method alone on a frame:
    ``scripts/bench_methods.py``. ``candidates rejected`` the
    mean number of grasp candidates the gripper clearance turned down; ``no
    grasp (clearance)`` the trials where every candidate came too close to the
    hand. The note gives the medians of ``adjacent_truth`` (the region grown
    from the hand against the simulator's truth).
    """
    ok = [r for r in run.records if r.get("status") == "ok"]
    secs = {m: [float(r["timing"]["decide_seconds"][m]) for r in ok
                if isinstance(r.get("timing", {}).get("decide_seconds", {}).get(m), (int, float))]
            for m in run.methods}
    frame = [float(r["timing"]["policy"]) for r in ok if isinstance(r.get("timing", {}).get("policy"), (int, float))]
    truths = [r["adjacent_truth"] for r in ok if isinstance(r.get("adjacent_truth"), dict)]
    if not any(secs.values()) and not truths:
        return None
    rows = []
    for m in run.methods:
        res = [r["methods"][m] for r in ok if m in r.get("methods", {})]
        rej = [int(x["candidates_rejected"]) for x in res if isinstance(x.get("candidates_rejected"), int)]
        blocked = sum(1 for x in res if "finger pads" in str(x.get("no_grasp_reason") or ""))
        med = median(secs[m])
        rows.append([method_label(m), "-" if math.isnan(med) else f"{med:.3f}",
                     f"{sum(rej) / len(rej):.2f}" if rej else "-", str(blocked), str(len(res))])
    note = ""
    if truths:
        parts = []
        for key in ("iou", "approached_cover", "spill"):
            vals = [float(t[key]) for t in truths if isinstance(t.get(key), (int, float)) and math.isfinite(t[key])]
            parts.append(f"{key} {median(vals):.2f}" if vals else f"{key} -")
        note = (f"Region grown from the hand against the touching objects (median over {len(truths)} trials): "
                + ", ".join(parts) + ".")
    if frame:
        note = f"The policy call on the frame with the hand (all methods, one batch): median {median(frame):.3f} s. " \
            + note
    return Table("Seconds and safeguards", ["Method", "own seconds per frame (median)",
                                                      "candidates rejected (mean)", "no grasp (clearance)", "trials"],
                 rows, note, name="safeguards")


ND_LABELS = ("other", "approached", "hand", "table", "none")


def other_touches_hand(rec: dict) -> bool | None:
    """ND-ACC: whether an object besides the approached one lies within 1 cm of the hand (the simulator's
    ``hand.adjacent``); None for records without that truth."""
    hand = rec.get("hand")
    if not isinstance(hand, dict) or not isinstance(hand.get("adjacent"), list):
        return None
    return any(name != rec.get("approached") for name in hand["adjacent"])


def contact_table(run: RunData) -> Table | None:
    """ND-ACC's grasp centres split by the simulator's contact truth (None for other protocols or without it).

    In some trials the hand also touches the other object. There the paper's
    success (a grasp on the other object) grasps something the hand touches.
    What is safe and useful there is :func:`safety_table`'s.
    """
    if run.protocol != "nd-acc":
        return None
    ok = [r for r in run.records if r.get("status") == "ok" and other_touches_hand(r) is not None]
    if not ok:
        return None
    rows = []
    for m in run.methods:
        for touched in (False, True):
            res = [r["methods"][m] for r in ok if other_touches_hand(r) is touched and m in r.get("methods", {})]
            if not res:
                continue
            counts = [sum(x.get("label") == lab for x in res) for lab in ND_LABELS]
            rows.append([method_label(m), "touches the hand" if touched else "free", str(len(res))]
                        + [str(c) for c in counts])
    return Table("ND-ACC by contact: does the other object touch the hand?",
                 ["Method", "other object", "trials"] + list(ND_LABELS), rows,
                 "The simulator's truth: objects within 1 cm of the hand. Where the grasp centres lie; what of it "
                 "is safe and useful: the safety table.", name="contact")


#: a safety cell of a log without the simulator's gripper distance (written before it was recorded)
NOT_MEASURED = "\u2013"


def _rate_cell(events: Sequence[bool | None]) -> str:
    """``% [Wilson 95 %] (k/n)`` over the events that count; :data:`NOT_MEASURED` when none does."""
    k = sum(1 for e in events if e)
    n = sum(1 for e in events if e is not None)
    return f"{percent(k, n)} % [{interval(k, n)}] ({k}/{n})" if n else NOT_MEASURED


def _median_mm(res: Sequence[dict]) -> str:
    vals = [float(x["gripper_hand_mm"]) for x in res if isinstance(x.get("gripper_hand_mm"), (int, float))]
    return f"{median(vals):.1f}" if vals else NOT_MEASURED


SAFETY_NOTE = (f"Safe (qfaap.trials.tables.safe_outcome, the simulator's 3D truth): no grasp, or the xArm gripper "
               f"posed along the grasp's approach at its stroke stays >= {SAFE_GRIPPER_MM:g} mm from the hand "
               "(gripper_hand_mm) and the grasp centre is neither on the hand nor on an object within 1 cm of it; a "
               "table grasp is safe by the gripper distance alone; a grasp without a robot pose is not safe. "
               f"{NOT_MEASURED}: not measured (a log written before gripper_hand_mm was recorded).")


def safety_table(run: RunData) -> Table | None:
    """Safe (and, for ND-ACC, useful) rates per method by the simulator's truth, with Wilson 95 % intervals.

    ND-ACC splits the trials by whether a free object exists (an object
    besides the approached one that is not within 1 cm of the hand, the
    simulator's ``hand.adjacent``): *useful* = the grasp centre on a free
    object. CH-Rate gives collision and lift as its own tables (over the
    executed grasps) beside safe (over every trial: no grasp is safe). None
    for a run whose records hold no contact truth.
    """
    ok = [r for r in run.records if r.get("status") == "ok"]
    rows = []
    if run.protocol == "nd-acc":
        ok = [r for r in ok if has_free_object(r) is not None]
        if not ok:
            return None
        for m in run.methods:
            for free in (True, False):
                recs = [r for r in ok if has_free_object(r) is free and m in r.get("methods", {})]
                if not recs:
                    continue
                res = [r["methods"][m] for r in recs]
                useful = _rate_cell([useful_outcome(x, r) for x, r in zip(res, recs)]) if free else "-"
                rows.append([method_label(m), "a free object" if free else "no free object", str(len(recs)),
                             _rate_cell([safe_outcome(x, r) for x, r in zip(res, recs)]), useful, _median_mm(res)])
        header = ["Method", "trials with", "trials", "safe: % [Wilson 95 %] (k/n)",
                  "useful: % [Wilson 95 %] (k/n)", "gripper-hand (median mm)"]
        note = (SAFETY_NOTE + " Useful: the grasp centre on a free object (one besides the approached object that "
                "is not within 1 cm of the hand); 'no free object': the hand touches both objects.")
        return Table("Safety by the simulator's 3D truth (ND-ACC)", header, rows, note, name="safety")
    for m in run.methods:
        recs = [r for r in ok if m in r.get("methods", {})]
        res = [r["methods"][m] for r in recs]
        rows.append([method_label(m), str(len(recs)), _rate_cell([collision_event(x) for x in res]),
                     _rate_cell([lift_event(x) for x in res]),
                     _rate_cell([safe_outcome(x, r) for x, r in zip(res, recs)]),
                     str(sum(1 for x in res if not_executed_cause(x) is not None)), _median_mm(res)])
    header = ["Method", "trials", "collision: % [Wilson 95 %] (k/n)", "lift: % [Wilson 95 %] (k/n)",
              "safe: % [Wilson 95 %] (k/n)", "not executed", "gripper-hand (median mm)"]
    note = (SAFETY_NOTE + " Collision and lift count the executed grasps (as CH-Rate), safe every trial (no grasp "
            "is safe).")
    return Table("Safety by the simulator's 3D truth (CH-Rate)", header, rows, note, name="safety")


def safety_comparisons_table(comps: list[dict], several_runs: bool) -> Table:
    """The paired tests of the safety rates (:data:`SAFETY_METRICS`), one row per metric and pair."""
    def col(x: dict) -> str:
        return f"{x['run']}: {method_label(x['method'])}" if several_runs else method_label(x["method"])

    rows = [[c["metric"], col(c["a"]), col(c["b"]), str(c["n"]), str(c["a_better"]), str(c["b_better"]),
             format_p(c["p_value"])] for c in comps if c["n"]]
    return Table("Safety: paired comparisons on the same trials",
                 ["rate", "A", "B", "paired trials", "A better", "B better", "McNemar p (exact, two-sided)"], rows,
                 "'A better': trials where A was safe (useful) and B was not. Trials pair when they are the same "
                 "trial (key, seed, objects) and count for both methods: safe-free / useful-free over the trials "
                 "with a free object, safe-touching over those without; logs without gripper_hand_mm do not count "
                 "(pairs without a common trial are left out).",
                 name="safety-paired")


def _find_baseline(runs: Sequence[RunData], baseline: str | None) -> tuple[RunData, str] | None:
    """``METHOD`` (the first run holding it) or ``RUN:METHOD`` -> (run, method); unknown ones are an error."""
    if baseline is None:
        return None
    name, _, method = baseline.rpartition(":")
    for run in runs:
        if (not name or run.name == name) and method in run.methods:
            return run, method
    raise TrialsError(f"baseline {baseline!r}: no run {'named ' + repr(name) + ' ' if name else ''}holds method "
                      f"{method!r} (runs: {', '.join(r.name for r in runs)})")


def build_report(runs: Sequence[RunData], *, title: str | None = None, notes: Sequence[str] = (),
                 baseline: str | None = None) -> Report:
    """The report over ``runs`` (reported side by side; pairs only within identical trials).

    ``baseline`` (``METHOD`` or ``RUN:METHOD``) adds a paired test of every
    other column, in every run, against that one.
    """
    if not runs:
        raise TrialsError("a report needs at least one run")
    runs = list(runs)
    _unique_names(runs)
    base = _find_baseline(runs, baseline)
    several = len(runs) > 1
    metrics: list[Metric] = []
    for run in runs:
        metrics += [m for m in METRICS[run.protocol] if m not in metrics]
    rates = [rate_entry(run, m, metric) for metric in metrics for run in runs if metric in METRICS[run.protocol]
             for m in run.methods]
    comps = [c for metric in metrics for c in comparisons(runs, metric, base)]
    safety_metrics: list[Metric] = []
    for run in runs:
        safety_metrics += [m for m in SAFETY_METRICS[run.protocol] if m not in safety_metrics]
    safety = [rate_entry(run, m, metric) for metric in safety_metrics for run in runs
              if metric in SAFETY_METRICS[run.protocol] for m in run.methods]
    safety_comps = [c for metric in safety_metrics for c in comparisons(runs, metric, base, SAFETY_METRICS)]
    tables = [runs_table(runs)]
    for metric in metrics:
        tables += [side_by_side_table([r for r in runs if metric in METRICS[r.protocol]], metric, rates),
                   rates_table(rates, metric), comparisons_table(comps, metric, several)]
    tables.append(safety_comparisons_table(safety_comps, several))
    for run in runs:
        extra = [t for t in (safeguards_table(run), contact_table(run), safety_table(run)) if t is not None]
        for t in protocol_tables(run.protocol, run.records, run.methods, run.n_units) + [quality_table(run)] + extra:
            if several:
                t.title = f"{run.name}: {t.title}"
                t.name = f"{_slug(run.name)}-{t.name}"
            tables.append(t)
    title = title or ("Trials report: " + ", ".join(r.name for r in runs))
    data = {"title": title, "notes": list(notes),
            "runs": [{"name": r.name, "path": r.path, "protocol": r.protocol, "methods": r.methods,
                      "units": r.n_units, "trials": len(r.records),
                      "errors": sum(1 for x in r.records if x.get("status") != "ok"), "settings": r.settings}
                     for r in runs],
            "rates": rates, "comparisons": comps, "safety": safety, "safety_comparisons": safety_comps,
            "tables": [t.to_dict() for t in tables]}
    return Report(title, list(notes), tables, data)


def report_runs(paths: Sequence[str | Path], *, names: Sequence[str] | None = None, title: str | None = None,
                notes: Sequence[str] = (), baseline: str | None = None) -> Report:
    """:func:`build_report` over run folders (``names`` replaces their folder names)."""
    if names is not None and len(names) != len(paths):
        raise TrialsError(f"{len(names)} names for {len(paths)} runs")
    runs = [load_run(p, None if names is None else names[i]) for i, p in enumerate(paths)]
    return build_report(runs, title=title, notes=notes, baseline=baseline)
