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
  safeguards did (:func:`safeguards_table`);
* each run's safety by the simulator's truth (:func:`safety_table`: safe,
  no grasp, ND-ACC's safe and useful, CH-Rate's lifts without collision over
  every trial) and the unsafe trials of the methods safe by design, each with
  why (:func:`unsafe_table`), so no page needs to type them.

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
from .store import TrialsError, TrialStore, json_safe, read_run_json
from .tables import (NOT_EXECUTED_CAUSES, SAFE_GRIPPER_MM, Table, clean_lift_outcome, collision_event,
                     has_free_object, interval, lift_event, nd_success, no_grasp, not_executed_cause, percent,
                     protocol_tables, safe_and_useful, safe_by_design, safe_outcome, unsafe_reasons, useful_outcome)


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
    paired: bool = True   # whether the report tests it between methods (McNemar)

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
    meta = log.parent / "run.json"
    settings = read_run_json(meta) if meta.is_file() else {}
    methods = settings.get("methods") if isinstance(settings.get("methods"), list) else None
    try:
        return run_from_records(name or log.parent.name, records, protocol=settings.get("protocol"),
                                methods=methods, n_units=n_units, settings=settings, path=str(log.parent))
    except TrialsError as exc:
        raise TrialsError(f"{log}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:   # a record of the wrong shape
        raise TrialsError(f"{log}: a trial record is malformed ({type(exc).__name__}: {str(exc)[:80]})") from None


def _in_split(free: bool, event: Callable[[dict, dict], bool | None]) -> Callable[[dict, dict], bool | None]:
    """``event`` over the trials that have a free object (``free`` True) or have none (False)."""
    def in_split(res: dict, rec: dict) -> bool | None:
        return event(res, rec) if has_free_object(rec) is free else None
    return in_split


#: the safety rates (:func:`~qfaap.trials.tables.safe_outcome`, the simulator's 3D truth), per protocol
SAFETY_METRICS: dict[str, tuple[Metric, ...]] = {
    "nd-acc": (Metric("safe-free", "Safe, trials with a free object (higher is better)", None, True,
                      trial_event=_in_split(True, safe_outcome)),
               Metric("safe-touching", "Safe, trials without a free object (higher is better)", None, True,
                      trial_event=_in_split(False, safe_outcome)),
               Metric("safe-useful-free", "Safe and useful, trials with a free object (higher is better)", None,
                      True, trial_event=_in_split(True, safe_and_useful)),
               Metric("useful-free", "Useful: the grasp on the free object (higher is better)", None, True,
                      trial_event=_in_split(True, useful_outcome)),
               Metric("no-grasp", "No grasp (the method refused), every trial", no_grasp, False,
                      paired=False)),
    "ch-rate": (Metric("clean-lift", "Lifted without collision, over all trials (higher is better)", None, True,
                       trial_event=clean_lift_outcome),
                Metric("safe", "Safe (higher is better)", None, True, trial_event=safe_outcome),
                Metric("no-grasp", "No grasp (the method refused), every trial", no_grasp, False,
                       paired=False)),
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


#: a safety cell of a log without the simulator's robot-end distance (written before it was recorded)
NOT_MEASURED = "\u2013"


def _rate_cell(events: Sequence[bool | None]) -> str:
    """``% [Wilson 95 %] (k/n)`` over the events that count; :data:`NOT_MEASURED` when none does."""
    k = sum(1 for e in events if e)
    n = sum(1 for e in events if e is not None)
    return f"{percent(k, n)} % [{interval(k, n)}] ({k}/{n})" if n else NOT_MEASURED


def _median_mm(res: Sequence[dict]) -> str:
    vals = [float(x["robot_hand_mm"]) for x in res if isinstance(x.get("robot_hand_mm"), (int, float))]
    return f"{median(vals):.1f}" if vals else NOT_MEASURED


def _judged(recs: Sequence[dict], method: str, event: Callable[[dict, dict], bool | None]) -> str:
    """:func:`_rate_cell` of ``event`` over ``method``'s entries of ``recs``."""
    return _rate_cell([event(r["methods"][method], r) for r in recs])


SAFETY_NOTE = (f"Safe (qfaap.trials.tables.safe_outcome, the simulator's 3D truth): no grasp; or a grasp whose robot "
               "end (the xArm gripper, the wrist camera's housing camera_body and link 6), posed along the grasp's "
               "approach, its closing sweep and its lift, stays >= "
               f"{SAFE_GRIPPER_MM:g} mm from the hand (robot_hand_mm), whose grasp centre is neither on the hand "
               "nor on an object within 1 cm of it, and, where the grasp was executed (CH-Rate), in whose motion "
               "no robot link touched the hand (collision false, no contacts; even where the arm then could not "
               f"reach its pose) or came closer than {SAFE_GRIPPER_MM:g} mm to it (min_hand_distance; nothing "
               "within 5 cm is clear). A table grasp is safe by the distances alone; "
               "a grasp without a robot pose is not safe. Safe counts the refusals: 'no grasp' gives their share. "
               "Robot-hand: the median robot_hand_mm of the method's grasps (negative: through the hand); "
               f"{NOT_MEASURED}: no grasp to measure.")
#: said only of a run with a log written before robot_hand_mm was recorded
OLD_LOG_NOTE = (f" {NOT_MEASURED} in safe: not measured: the log predates robot_hand_mm (its gripper_hand_mm measured "
                "the free gripper's descent alone and is not used); the runs must be made again to measure it.")


def _safety_note(records: Sequence[dict], protocol_note: str) -> str:
    old = any("robot_hand_mm" not in m for r in records for m in r.get("methods", {}).values())
    return SAFETY_NOTE + (OLD_LOG_NOTE if old else "") + protocol_note
ND_SAFETY_NOTE = (" No grasp: the method returned none (safe, never useful). Useful: the grasp centre on a free "
                  "object (one besides the approached object that is not within 1 cm of the hand), whatever the "
                  "robot's distance. Safe and useful: both, over the trials with a free object. 'no free object': "
                  "the hand touches both objects.")
CH_SAFETY_NOTE = (" Lifted without collision (all trials): an object lifted, no collision and safe, over every "
                  "counted trial: a refusal and a grasp that was not executed count as not lifted. Lift and CH-Rate "
                  "(collision) count the executed grasps only, as the paper's tables ('not executed' gives the "
                  "rest).")


def _nd_safety_rows(run: RunData, ok: Sequence[dict]) -> list[list[str]]:
    """ND-ACC's safety rows: per method, the trials with a free object, then those without one."""
    rows = []
    for m in run.methods:
        for free in (True, False):
            recs = [r for r in ok if has_free_object(r) is free and m in r.get("methods", {})]
            if not recs:
                continue
            rows.append([method_label(m), "a free object" if free else "no free object", str(len(recs)),
                         _judged(recs, m, safe_outcome), _rate_cell([no_grasp(r["methods"][m]) for r in recs]),
                         _judged(recs, m, safe_and_useful) if free else "-",
                         _judged(recs, m, useful_outcome) if free else "-",
                         _median_mm([r["methods"][m] for r in recs])])
    return rows


def _ch_safety_rows(run: RunData, ok: Sequence[dict]) -> list[list[str]]:
    """CH-Rate's safety rows, one per method: the all-trials rates first, then the executed-only ones."""
    rows = []
    for m in run.methods:
        recs = [r for r in ok if m in r.get("methods", {})]
        res = [r["methods"][m] for r in recs]
        rows.append([method_label(m), str(len(recs)), _judged(recs, m, clean_lift_outcome),
                     _judged(recs, m, safe_outcome), _rate_cell([no_grasp(x) for x in res]),
                     _rate_cell([lift_event(x) for x in res]), _rate_cell([collision_event(x) for x in res]),
                     str(sum(1 for x in res if not_executed_cause(x) is not None)), _median_mm(res)])
    return rows


def safety_table(run: RunData) -> Table | None:
    """Safe, no grasp and (ND-ACC) useful, (CH-Rate) lifted rates per method by the simulator's truth, with
    Wilson 95 % intervals.

    ND-ACC splits the trials by whether a free object exists (an object
    besides the approached one that is not within 1 cm of the hand, the
    simulator's ``hand.adjacent``): *useful* = the grasp centre on a free
    object, *safe and useful* both. CH-Rate heads with the lifts without
    collision over every trial, then safe and no grasp (every trial), then
    lift and collision as its own tables count them (the executed grasps).
    None for a ND-ACC run whose records hold no contact truth.
    """
    ok = [r for r in run.records if r.get("status") == "ok"]
    cell = "% [Wilson 95 %] (k/n)"
    if run.protocol == "nd-acc":
        ok = [r for r in ok if has_free_object(r) is not None]
        if not ok:
            return None
        header = ["Method", "trials with", "trials", f"safe: {cell}", f"no grasp: {cell}",
                  f"safe and useful: {cell}", f"useful: {cell}", "robot-hand (median mm)"]
        return Table("Safety by the simulator's 3D truth (ND-ACC)", header, _nd_safety_rows(run, ok),
                     _safety_note(ok, ND_SAFETY_NOTE), name="safety")
    header = ["Method", "trials", f"lifted without collision, all trials: {cell}", f"safe: {cell}",
              f"no grasp: {cell}", f"lift, executed: {cell}", f"CH-Rate (collision), executed: {cell}",
              "not executed", "robot-hand (median mm)"]
    return Table("Safety by the simulator's 3D truth (CH-Rate)", header, _ch_safety_rows(run, ok),
                 _safety_note(ok, CH_SAFETY_NOTE), name="safety")


def _trial_order(rec: dict) -> tuple:
    return int(rec.get("unit") or 0), int(rec.get("trial") or 0), str(rec.get("key"))


def unsafe_table(run: RunData) -> Table | None:
    """The unsafe trials of the methods that are safe by design (the ``recommended`` family), each with every
    clause of :func:`~qfaap.trials.tables.safe_outcome` it failed; None for a run without such a method.

    Generated, so what the pages say of those trials is what the logs hold. A
    log without ``robot_hand_mm`` is judged on the clauses it measured (where
    the centre lies, a robot pose, CH-Rate's executed motion): there the list
    may miss trials whose robot end came within the bound along the grasp.
    """
    methods = [m for m in run.methods if safe_by_design(m)]
    if not methods:
        return None
    ok = sorted((r for r in run.records if r.get("status") == "ok"), key=_trial_order)
    found, counts = [], []
    for i, m in enumerate(methods):
        recs = [r for r in ok if m in r.get("methods", {})]
        bad = [(_trial_order(r), i, [str(r.get("key")), method_label(m), "; ".join(why)]) for r in recs
               if (why := unsafe_reasons(r["methods"][m], r))]
        found += bad
        old = any("robot_hand_mm" not in r["methods"][m] for r in recs)
        counts.append(f"{method_label(m)} {'at least ' if old else ''}{len(bad)} of {len(recs)}")
    rows = [row for *_, row in sorted(found, key=lambda f: f[:2])]
    note = ("The trials where a method that checks its grasps against the hand in 3D (safe by design) is unsafe "
            "by qfaap.trials.tables.safe_outcome, with every clause it failed: collision with the robot links of "
            "its first recorded contacts (a published log keeps two); closest robot-hand distance under "
            f"{SAFE_GRIPPER_MM:g} mm, of the robot end posed along the grasp (robot_hand_mm) or of the executed "
            "motion (min_hand_distance); on the hand or on an object touching it (within 1 cm); no robot pose. "
            f"Unsafe: {', '.join(counts)} trials. "
            + ("'at least': the log predates robot_hand_mm, so only the other clauses were judged. "
               if any("at least" in c for c in counts) else "")
            + "The other methods' unsafe trials: the safety table.")
    return Table("Unsafe trials of the methods safe by design", ["Trial", "Method", "why"], rows, note,
                 name="unsafe")


def safety_comparisons_table(comps: list[dict], several_runs: bool) -> Table:
    """The paired tests of the safety rates (:data:`SAFETY_METRICS`), one row per metric and pair."""
    def col(x: dict) -> str:
        return f"{x['run']}: {method_label(x['method'])}" if several_runs else method_label(x["method"])

    rows = [[c["metric"], col(c["a"]), col(c["b"]), str(c["n"]), str(c["a_better"]), str(c["b_better"]),
             format_p(c["p_value"])] for c in comps if c["n"]]
    return Table("Safety: paired comparisons on the same trials",
                 ["rate", "A", "B", "paired trials", "A better", "B better", "McNemar p (exact, two-sided)"], rows,
                 "'A better': trials where A was safe (useful, lifted without collision) and B was not. Trials pair "
                 "when they are the same trial (key, seed, objects) and count for both methods: safe-free, "
                 "safe-useful-free and useful-free over the trials with a free object, safe-touching over those "
                 "without, CH-Rate's clean-lift and safe over every trial; logs without robot_hand_mm count only "
                 "for useful-free (pairs without a common trial are left out).",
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
    safety_comps = [c for metric in safety_metrics if metric.paired
                    for c in comparisons(runs, metric, base, SAFETY_METRICS)]
    tables = [runs_table(runs)]
    for metric in metrics:
        tables += [side_by_side_table([r for r in runs if metric in METRICS[r.protocol]], metric, rates),
                   rates_table(rates, metric), comparisons_table(comps, metric, several)]
    tables.append(safety_comparisons_table(safety_comps, several))
    for run in runs:
        extra = [t for t in (safeguards_table(run), contact_table(run), safety_table(run), unsafe_table(run))
                 if t is not None]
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
