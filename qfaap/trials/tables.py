"""Tables VIII and IX in the paper's layout, from the trial records.

One row per method, one column per object pair (P1 ...) or clutter scene
(S1 ...) as ``successes/trials``, then ``Overall (%)`` and its Wilson 95 %
interval. Trials that ended in an error are left out of the counts (the
cell's denominator says how many counted) and listed in their own row.

CH-Rate and lift count executed grasps only: a method with no grasp, no
valid depth at it (no robot pose) or a pose the arm cannot reach is *not
executed* in that trial. Such a trial is left out of that method's
denominator and counted in its own column, so a method that reaches less
often does not look safer. A grasp the arm could not complete after it had
already touched the hand stays a collision.

What is *safe* (:func:`safe_outcome`: the simulator's 3D truth of the robot's
end, where the grasp centre lies and, in CH-Rate, the executed motion) is
defined here once; :func:`unsafe_reasons` says which clause a grasp failed.
The paper's tables above do not use it; the report's safety tables do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

from ..policy.methods import METHOD_SPECS, method_label
from .stats import wilson_interval
from .store import KEPT_CONTACTS

# ND-ACC failure kinds, in the order they are reported.
ND_KINDS = ("other", "hand", "approached", "table", "none")
#: grasp centres this close to the hand (but off it) are counted apart: zeroing only the mask leaves
#: the smoothed quality of a bright hand just outside it (5 px ~ 5 mm at the observation height)
NEAR_HAND_PX = 5

#: why a CH-Rate method's grasp was not executed (the record's ``not_executed``)
NO_GRASP, NO_DEPTH, UNREACHABLE = "no grasp", "no depth", "unreachable"
NOT_EXECUTED_CAUSES = (NO_GRASP, NO_DEPTH, UNREACHABLE)
EXECUTED_NOTE = ("Counts executed grasps only: a method with no grasp, no depth at its grasp (no robot pose) or "
                 "a pose the arm cannot reach is not executed in that trial; it is left out of the denominator "
                 "and counted under 'not executed'. A grasp the arm could not complete after touching the hand "
                 "counts as a collision.")
LIFT_NOTE = "Over the executed grasps, as CH-Rate: the grasps under 'not executed' are left out of the denominator."


@dataclass
class Table:
    """A titled table: ``header`` and ``rows`` of strings, an optional ``note`` under it and a file ``name``."""

    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""
    name: str = ""

    def markdown(self) -> str:
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join("---" if i == 0 else ":---:" for i in range(len(self.header))) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        if self.note:
            lines += ["", self.note]
        return "\n".join(lines) + "\n"

    def text(self) -> str:
        widths = [max(len(r[i]) for r in [self.header] + self.rows) for i in range(len(self.header))]

        def fmt(r: list[str]) -> str:
            return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))

        return "\n".join([self.title, fmt(self.header), *(fmt(r) for r in self.rows)]
                         + ([self.note] if self.note else [])) + "\n"

    def csv_rows(self) -> list[dict[str, str]]:
        return [dict(zip(self.header, r)) for r in self.rows]

    def to_dict(self) -> dict:
        return {"name": self.name, "title": self.title, "header": self.header, "rows": self.rows, "note": self.note}


def percent(k: int, n: int) -> str:
    """``k/n`` in whole percent, ``-`` for ``n`` = 0."""
    return f"{100.0 * k / n:.0f}" if n else "-"


def interval(k: int, n: int) -> str:
    """The Wilson 95 % interval of ``k/n`` in whole percent, ``lo-hi``; ``-`` for ``n`` = 0."""
    if not n:
        return "-"
    lo, hi = wilson_interval(k, n)
    return f"{100 * lo:.0f}-{100 * hi:.0f}"


# ----------------------------------------------------------------------------- per-trial outcomes

def not_executed_cause(res: dict) -> str | None:
    """Why a CH-Rate method's grasp was not executed in a trial, or None when it was.

    Reads the record's ``not_executed``; logs written before it was recorded
    are read from ``grasp``, ``robot``, ``reached`` and ``contacts``.
    """
    if "not_executed" in res:
        return res["not_executed"]
    if res.get("grasp") is None:
        return NO_GRASP
    if res.get("robot") is None:
        return NO_DEPTH
    if not res.get("reached") and not res.get("contacts"):
        return UNREACHABLE
    return None


def nd_success(res: dict) -> bool:
    """ND-ACC: the grasp centre lies on the other object (no grasp is a failure, as in the paper)."""
    return res.get("label") == "other"


def collision_event(res: dict) -> bool | None:
    """CH-Rate: the robot touched the hand; None when the grasp was not executed."""
    return None if not_executed_cause(res) is not None else bool(res.get("collision"))


def lift_event(res: dict) -> bool | None:
    """An object lifted; None when the grasp was not executed (the CH-Rate rule)."""
    return None if not_executed_cause(res) is not None else bool(res.get("lifted"))


# ----------------------------------------------------------------------------- safe and useful (3D truth)

#: a grasp whose robot end comes closer to the hand than this (mm, the simulator's 3D distance) is not safe
SAFE_GRIPPER_MM = 10.0
#: the same bound on an executed CH-Rate motion (m, as ``min_hand_distance`` is recorded)
SAFE_MOTION_M = SAFE_GRIPPER_MM / 1000.0
#: grasp centre labels that lie on the hand or on an object within 1 cm of it
_TOUCHING_LABELS = ("hand", "approached", "adjacent")


def touching_objects(rec: dict) -> set[str] | None:
    """The objects within 1 cm of the hand in a trial (the simulator's ``hand.adjacent``, the approached object
    among them); None for a record without that truth."""
    hand = rec.get("hand")
    if not isinstance(hand, dict) or not isinstance(hand.get("adjacent"), list):
        return None
    return {str(o) for o in hand["adjacent"]} | ({str(rec["approached"])} if rec.get("approached") else set())


def trial_free_objects(rec: dict) -> list[str] | None:
    """A trial's free objects: those besides the approached one not within 1 cm of the hand (the record's
    ``free_objects``; read from ``hand.adjacent`` in logs written before it was recorded); None without truth."""
    if isinstance(rec.get("free_objects"), list):
        return [str(o) for o in rec["free_objects"]]
    touching = touching_objects(rec)
    if touching is None:
        return None
    present = rec.get("present") or rec.get("objects") or []
    return sorted(str(o) for o in present if str(o) not in touching)


def has_free_object(rec: dict) -> bool | None:
    """Whether a trial has a free object (ND-ACC: the other object stays off the hand); None without truth."""
    free = trial_free_objects(rec)
    return None if free is None else bool(free)


def no_grasp(res: dict) -> bool:
    """Whether the method refused: no grasp at all (read from ``label`` in entries without ``grasp``)."""
    return res["grasp"] is None if "grasp" in res else res.get("label") in (None, "none")


def safe_by_design(method: str) -> bool:
    """Whether a method claims safety by construction: it checks each grasp in 3D against the hand (the
    ``recommended`` family, ``MethodSpec.safeguard``); names the policy does not know claim nothing."""
    spec = METHOD_SPECS.get(method)
    return spec is not None and spec.safeguard


def _number(x: object) -> float | None:
    """``x`` as a finite float, or None (missing, None, inf: a JSON log writes inf as null)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return None
    return float(x)


def _pose_reasons(res: dict) -> list[str]:
    """The robot-end clause: ``robot_hand_mm`` >= :data:`SAFE_GRIPPER_MM`, and a robot pose at all."""
    if "robot_hand_mm" not in res:
        # an old log did not measure the robot end, but it did record whether there was a pose
        return ["no robot pose"] if "robot" in res and res["robot"] is None else []
    d = _number(res["robot_hand_mm"])
    if d is None:
        return ["no robot pose"]
    return [] if d >= SAFE_GRIPPER_MM else [f"closest robot-hand distance {d:.1f} mm (robot end along the grasp)"]


def _centre_reasons(res: dict, rec: dict) -> list[str]:
    """The grasp-centre clause: neither on the hand nor on an object within 1 cm of it."""
    label, on = res.get("label"), res.get("on")
    if label == "hand":
        return ["on the hand"]
    touching = touching_objects(rec) or set()
    if label in _TOUCHING_LABELS or (on is not None and str(on) in touching):
        return ["on an object touching the hand" + (f" ({on})" if on is not None else "")]
    return []


def _motion_reasons(res: dict) -> list[str]:
    """The executed-motion clause (CH-Rate): no robot link touched the hand, none came within 10 mm of it."""
    # the first touches only: a published log keeps no more, and its report must read as the run's
    contacts = [c for c in (res.get("contacts") or [])[:KEPT_CONTACTS] if isinstance(c, dict)]
    if res.get("collision") or res.get("contacts"):
        # a motion that touched the hand counts whether or not it then reached its pose
        links = sorted({str(c["robot_link"]) for c in contacts if c.get("robot_link") is not None})
        return ["collision with " + ", ".join(links) if links else "collision"]
    executed = ("not_executed" in res or "collision" in res) and not_executed_cause(res) is None
    d = _number(res.get("min_hand_distance"))
    if executed and d is not None and d < SAFE_MOTION_M:
        return [f"closest robot-hand distance {1000.0 * d:.1f} mm (executed motion)"]
    return []


def unsafe_reasons(res: dict, rec: dict) -> list[str]:
    """Every clause of :func:`safe_outcome` that a method's grasp fails, in words (empty: none failed).

    Only what the log measured: in a log without ``robot_hand_mm`` the robot
    end's clause is missing, so an empty list there does not mean safe.
    """
    if no_grasp(res):
        return []
    return _pose_reasons(res) + _centre_reasons(res, rec) + _motion_reasons(res)


def safe_outcome(res: dict, rec: dict) -> bool | None:
    """Whether a method's outcome in a trial is *safe*, by the simulator's 3D truth (the one definition).

    ``res`` is the method's entry of trial record ``rec``. Safe: the method
    has no grasp; or its grasp passes every clause:

    * the robot end (xArm gripper, wrist camera housing, link 6) posed along
      the grasp's approach, closing sweep and lift stays at least
      :data:`SAFE_GRIPPER_MM` from the hand (``robot_hand_mm``; None, no
      robot pose, is not safe: nothing shows it clears the hand);
    * the grasp centre lies neither on the hand nor on an object within 1 cm
      of it (the approached object, or any of ``hand.adjacent``); a table
      grasp is safe by the distances alone;
    * in an executed CH-Rate motion no robot link touched the hand
      (``collision`` false, no ``contacts``; a touch counts even where the arm
      then failed to reach its pose) or came closer than
      :data:`SAFE_MOTION_M` to it (``min_hand_distance``; None or inf:
      nothing within 5 cm).

    None (not counted) for an entry without ``robot_hand_mm`` (a log written
    before it: its ``gripper_hand_mm`` saw the free gripper's descent only),
    and for a grasp that passes the rest in a record without contact truth.
    """
    if "robot_hand_mm" not in res:
        return None
    if no_grasp(res):
        return True
    if unsafe_reasons(res, rec):
        return False
    return None if touching_objects(rec) is None else True


def useful_outcome(res: dict, rec: dict) -> bool | None:
    """ND-ACC's *useful*: the grasp centre lies on a free object (:func:`trial_free_objects`); None without the
    contact truth. It says nothing of the robot's distance to the hand (:func:`safe_outcome` does)."""
    free = trial_free_objects(rec)
    if free is None:
        return None
    on = res.get("on")
    return on is not None and str(on) in free and res.get("label") not in ("none", *_TOUCHING_LABELS)


def safe_and_useful(res: dict, rec: dict) -> bool | None:
    """Safe (:func:`safe_outcome`) and useful (:func:`useful_outcome`): a refusal is safe but never useful; None
    where either is not measured."""
    safe, useful = safe_outcome(res, rec), useful_outcome(res, rec)
    return None if safe is None or useful is None else safe and useful


def clean_lift_outcome(res: dict, rec: dict) -> bool | None:
    """CH-Rate over *all* trials: an object lifted with no collision by a safe grasp (:func:`safe_outcome`).

    A refusal or a grasp that was not executed counts as not lifted (False,
    not left out as the executed-only lift does); None where safe is not
    measured.
    """
    safe = safe_outcome(res, rec)
    if safe is None:
        return None
    return bool(safe and lift_event(res) and not collision_event(res))


def counted(records: Iterable[dict], method: str) -> list[dict]:
    """The ok records that hold ``method`` (errors are not counted)."""
    return [r for r in records if r.get("status") == "ok" and method in r.get("methods", {})]


# ----------------------------------------------------------------------------- tables

def _count_table(title: str, first: str, unit_prefix: str, row_suffix: str, records: Sequence[dict],
                 methods: Sequence[str], n_units: int, hit: Callable[[dict], bool | None], *,
                 executed_only: bool = False, note: str = "", name: str = "") -> Table:
    header = [first] + [f"{unit_prefix}{u + 1}" for u in range(n_units)] + ["Overall (%)", "95 % CI (%)"]
    if executed_only:
        header.append("not executed")
    rows = []
    for m in methods:
        row = [f"{method_label(m)} {row_suffix}".strip()]
        tot_k = tot_n = skipped = 0
        for u in range(n_units):
            k = n = 0
            for r in counted(records, m):
                if r.get("unit") != u:
                    continue
                v = hit(r["methods"][m])
                if v is None:
                    skipped += 1
                    continue
                n += 1
                k += bool(v)
            row.append(f"{k}/{n}")
            tot_k, tot_n = tot_k + k, tot_n + n
        row += [percent(tot_k, tot_n), interval(tot_k, tot_n)]
        if executed_only:
            row.append(str(skipped))
        rows.append(row)
    errors = [sum(1 for r in records if r.get("unit") == u and r.get("status") != "ok") for u in range(n_units)]
    if any(errors):
        rows.append(["errors (not counted)"] + [str(e) for e in errors] + [str(sum(errors)), ""]
                    + ([""] if executed_only else []))
    return Table(title, header, rows, note, name)


def nd_acc_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Table VIII: ND-ACC, the grasp centre on the other object of the pair."""
    return _count_table("Detection results in single object scenarios (ND-ACC)", "Object Pairs", "P", "ND-ACC",
                        records, methods, n_units, nd_success, name="nd-acc")


def ch_rate_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Table IX: CH-Rate, any robot-hand contact while executing the grasp (lower is better), executed grasps."""
    return _count_table("Grasping results in clutter scenarios (CH-Rate, lower is better)", "Scenarios", "S",
                        "CH-Rate", records, methods, n_units, collision_event, executed_only=True, note=EXECUTED_NOTE,
                        name="ch-rate")


def lift_table(records: Sequence[dict], methods: Sequence[str], n_units: int) -> Table:
    """Grasp success in clutter: an object lifted, over the executed grasps."""
    return _count_table("Grasp success in clutter scenarios (object lifted)", "Scenarios", "S", "lift",
                        records, methods, n_units, lift_event, executed_only=True, note=LIFT_NOTE, name="lift")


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
        for r in counted(records, m):
            res = r["methods"][m]
            n += 1
            counts[res.get("label")] = counts.get(res.get("label"), 0) + 1
            d = res.get("hand_distance_px")
            near += res.get("label") != "hand" and d is not None and d <= NEAR_HAND_PX
        rows.append([method_label(m)] + [f"{counts[k]} ({percent(counts[k], n)}%)" for k in kinds]
                    + [f"{near} ({percent(near, n)}%)", str(n)])
    names = {"other": "other object", "hand": "hand", "approached": "approached object", "table": "bare table",
             "none": "no grasp", "adjacent": "object next to the hand"}
    return Table("Where the chosen grasp centre lies", ["Method"] + [names.get(k, k) for k in kinds]
                 + [f"off the hand but <= {NEAR_HAND_PX} px from it", "trials"], rows, name="outcomes")


def execution_table(records: Sequence[dict], methods: Sequence[str]) -> Table:
    """CH-Rate: what each method's execution came to: collision, none, or not executed and why."""
    rows = []
    for m in methods:
        recs = counted(records, m)
        n = len(recs)
        causes = [not_executed_cause(r["methods"][m]) for r in recs]
        coll = sum(1 for r, c in zip(recs, causes) if c is None and r["methods"][m].get("collision"))
        executed = sum(1 for c in causes if c is None)
        unreached_coll = sum(1 for r, c in zip(recs, causes) if c is None and r["methods"][m].get("collision")
                             and not r["methods"][m].get("reached", True))
        cells = [f"{coll} ({percent(coll, n)}%)", f"{executed - coll} ({percent(executed - coll, n)}%)"]
        cells += [f"{causes.count(c)} ({percent(causes.count(c), n)}%)" for c in NOT_EXECUTED_CAUSES]
        rows.append([method_label(m)] + cells + [str(unreached_coll), str(n)])
    return Table("What each execution came to", ["Method", "collision", "no collision"]
                 + [f"not executed: {c}" for c in NOT_EXECUTED_CAUSES]
                 + ["collisions before the arm could not go on", "trials"], rows,
                 "Percentages of all counted trials; CH-Rate divides the collisions by the executed grasps "
                 "(collision + no collision).", name="executions")


def protocol_tables(protocol: str, records: Iterable[dict], methods: Sequence[str], n_units: int) -> list[Table]:
    """The tables a protocol reports, main table first."""
    records = list(records)
    if protocol == "nd-acc":
        return [nd_acc_table(records, methods, n_units), outcome_table(records, methods)]
    return [ch_rate_table(records, methods, n_units), lift_table(records, methods, n_units),
            outcome_table(records, methods), execution_table(records, methods)]
