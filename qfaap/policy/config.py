"""The settings of the QFAAP policy (:class:`PolicyConfig`), and their one definition for every command.

:class:`PolicyConfig` is what :class:`qfaap.policy.QfaapPolicy` runs with.
The commands that run the policy (``sim-trials``, ``run-frames``) expose a
subset of its fields as their own flags and YAML keys; they declare each with
:func:`policy_field`, which takes the default and the help from
:class:`PolicyConfig` (a command may change the default, e.g. ``sim-trials``'
``grasp_depth``), and hand them back with :func:`policy_settings`. So a policy
setting is defined once, and a new one reaches a command by one line.

Nothing here imports torch, so the command configs load for ``qfaap --help``;
:mod:`qfaap.policy` re-exports :class:`PolicyConfig` and :class:`PolicyError`.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

from ..config import compile_field, precision_field
from ..errors import QfaapError
from ..runtime.precision import check_precision
from ..sim.xarm import GRIPPER_MAX_OPENING

__all__ = ["POLICY_FIELDS", "PolicyConfig", "PolicyError", "policy_field", "policy_settings"]


class PolicyError(QfaapError, ValueError):
    """Bad policy input: an unknown method, a frame of the wrong size, a depth model asked to take a patch,
    a method that needs depth on a frame without it, a bad policy setting."""


@dataclass
class PolicyConfig:
    """Knobs of the policy. Defaults follow the paper's robot experiments (N = 5) and the reference decoding."""

    pqgd_iters: int = field(default=5, metadata={"help": "PQGD iterations N in the hand (robot experiments: 5)"})
    pqgd_step: float = field(default=0.008, metadata={"help": "PQGD step delta (fraction of the pixel range)"})
    pqgd_eps: float = field(default=8 / 255, metadata={"help": "PQGD projection radius epsilon"})
    quality_norm: Literal["minmax", "none"] = field(
        default="minmax", metadata={"help": "quality normalisation inside the PQGD loss (SPEC §5)"})
    safety_margin_px: int = field(
        default=0, metadata={"help": "also zero Q within this many pixels of the hand (after smoothing)"})
    min_quality: float = field(
        default=0.2, metadata={"help": "no grasp when the best smoothed quality is not above this (reference: 0.2)"})
    depth_window: int = field(
        default=5, metadata={"help": "side (px) of the window whose median valid depth places the grasp"})
    grasp_depth: float = field(
        default=0.01, metadata={"help": "m: the TCP goes this far beyond the seen surface along the optical axis"})
    min_tcp_height: float | None = field(
        default=None, metadata={"help": "m: lowest TCP z in the robot frame (e.g. just above the table)"})
    stroke_scale: float = field(default=1.0, metadata={"help": "Eq. 17: stroke = scale * width_m + offset"})
    stroke_offset: float = field(default=0.01, metadata={"help": "Eq. 17: m added to the measured width"})
    max_stroke: float = field(default=GRIPPER_MAX_OPENING, metadata={
        "help": "m: the gripper's full stroke (xArm: 84 mm, qfaap.sim.xarm)"})
    noise_seed: int = field(default=0, metadata={"help": "seed of the noise-sz control patch"})
    clearance_mm: float = field(default=0.0, metadata={
        "help": "gripper clearance on any method: reject candidates whose gripper comes within this many mm of "
                "the hand (0: off; --clearance-check says how that is judged)"})
    clearance_check: Literal["box", "pads"] = field(default="box", metadata={
        "help": "how clearance_mm is judged: box (the 3D gripper, its fingers, palm and approach, against the "
                "hand's points) or pads (the older test: the finger pads' image rectangles only)"})
    candidates: int = field(default=20, metadata={
        "help": "with a clearance: how many local maxima of the quality map are tried, best first"})
    candidate_spacing_px: int = field(default=10, metadata={
        "help": "with a clearance: candidates are maxima of a window of 2 * this + 1 px, at least this far apart"})
    clearance_depth_m: float | None = field(default=None, metadata={
        "help": "m: the depth the clearance assumes on frames without any depth image (none: such frames "
                "are an error)"})
    adjacent_height_mm: float = field(default=5.0, metadata={
        "help": "adjacent-sz: a pixel stands on the table unless it is this many mm above the fitted plane"})
    adjacent_jump_mm: float = field(default=8.0, metadata={
        "help": "adjacent-sz: a depth step larger than this (mm) between neighbours stops the growth"})
    adjacent_touch_mm: float = field(default=15.0, metadata={
        "help": "adjacent-sz: what stands above the table this close (mm) to the hand touches it"})
    min_object_height_mm: float = field(default=0.0, metadata={
        "help": "only grasp where the surface stands at least this many mm above the table plane fitted to the "
                "depth image (0: off; any method): a grasp on the bare table grasps nothing"})
    safeguard_clearance_mm: float = field(default=10.0, metadata={
        "help": "recommended methods: the 3D gripper (fingers, palm, approach) must clear the hand by this many mm"})
    safeguard_object_height_mm: float = field(default=5.0, metadata={
        "help": "recommended methods: only surfaces this many mm above the fitted table plane are objects"})
    safeguard_touch_mm: float = field(default=12.0, metadata={
        "help": "recommended methods: an object touches the hand where a hand point lies this close (mm, along "
                "the table: the simulator's 10 mm and 2 px) and the hand's underside there is not "
                "safeguard_gap_mm clear above the object (scripts/probe_touching.py)"})
    safeguard_gap_mm: float = field(default=10.0, metadata={
        "help": "recommended methods: a hand whose underside (its seen surface less its width) passes this many mm "
                "or more above an object's top only overhangs it"})
    check_margin_mm: float = field(default=3.0, metadata={
        "help": "mm the 3D check adds to every clearance it tests, so a passed check holds by the simulator's "
                "truth: kinematically the slabs (3 mm bands, 1 mm rays, snapped openings) fall up to 0.9 mm short "
                "(tests/sim/test_check_vs_truth.py), the rest is for the arm's tracking error"})
    hand_beyond_view_mm: float = field(default=0.0, metadata={
        "help": "3D check: where the hand mask meets the edge of the view, assume the hand goes on this many mm "
                "past it, at the depth of its edge pixels (the closest hand point of a grasp that passed the "
                "check can lie outside the camera's view: scripts/probe_unseen_hand.py); 0: off"})
    scene_share: float = field(default=0.05, metadata={
        "help": "3D check: a candidate whose fingers hold more than this share of the scene points under them "
                "would hit an object or the table, and is rejected"})
    search_limit: int = field(default=0, metadata={
        "help": "recommended methods: how many free-object pixels, best quality first, the whole-map search checks "
                "(0: all of them)"})
    # switches, not numbers: _RULES (the numeric fields) leaves them out; they stay before precision, the last field
    wrist_turn: bool = field(default=True, metadata={
        "help": "the 3D check may take a grasp with the gripper turned half a turn about its tool axis when only "
                "that keeps the wrist camera off the hand (the robot is then sent yaw + pi)"})
    compile: bool = compile_field()
    precision: str = precision_field()

    def __post_init__(self) -> None:
        try:
            check_precision(self.precision)
        except QfaapError as exc:
            raise PolicyError(str(exc)) from None
        if self.clearance_check not in ("box", "pads"):
            raise PolicyError(f"clearance_check must be box or pads, got {self.clearance_check!r}")
        for name, rule in _RULES.items():
            _check(name, getattr(self, name), rule)


class _Rule(NamedTuple):
    """The valid values of one numeric setting: ``kind`` and ``value <op> bound`` (no ``op``: any finite value).

    ``kind`` is ``count`` (an int), ``px`` (an int number of pixels) or ``real`` (an int or float; finite unless
    ``finite`` is False, nan never). ``optional``: None is also valid. ``note`` ends the error's rule.
    """

    kind: Literal["count", "px", "real"]
    op: Literal[">=", ">", "<"] | None = None
    bound: float = 0
    optional: bool = False
    finite: bool = True
    note: str = ""


_OPS = {">=": operator.ge, ">": operator.gt, "<": operator.lt}

#: every numeric field of PolicyConfig and its valid values (tests/test_policy_config.py checks none is missing)
_RULES: dict[str, _Rule] = {
    "pqgd_iters": _Rule("count", ">=", 0),
    "pqgd_step": _Rule("real", ">", 0),
    "pqgd_eps": _Rule("real", ">=", 0),
    "safety_margin_px": _Rule("px", ">=", 0),
    "min_quality": _Rule("real", "<", math.inf, finite=False, note=" (-inf: every peak counts)"),
    "depth_window": _Rule("px", ">=", 1),
    "grasp_depth": _Rule("real", ">=", 0, note=" (m beyond the seen surface)"),
    "min_tcp_height": _Rule("real", optional=True),
    "stroke_scale": _Rule("real", ">", 0),
    "stroke_offset": _Rule("real"),
    "max_stroke": _Rule("real", ">", 0),
    "noise_seed": _Rule("count", ">=", 0),
    "clearance_mm": _Rule("real", ">=", 0, note=" (0: off)"),
    "candidates": _Rule("count", ">=", 1),
    "candidate_spacing_px": _Rule("px", ">=", 1),
    "clearance_depth_m": _Rule("real", ">", 0, optional=True),
    "adjacent_height_mm": _Rule("real", ">=", 0),
    "adjacent_jump_mm": _Rule("real", ">=", 0),
    "adjacent_touch_mm": _Rule("real", ">=", 0),
    "min_object_height_mm": _Rule("real", ">=", 0, note=" (0: off)"),
    "safeguard_clearance_mm": _Rule("real", ">=", 0),
    "safeguard_object_height_mm": _Rule("real", ">=", 0),
    "safeguard_touch_mm": _Rule("real", ">=", 0),
    "safeguard_gap_mm": _Rule("real", ">=", 0),
    "check_margin_mm": _Rule("real", ">=", 0),
    "hand_beyond_view_mm": _Rule("real", ">=", 0, note=" (0: off)"),
    "scene_share": _Rule("real", ">=", 0),
    "search_limit": _Rule("count", ">=", 0, note=" (0: every free pixel)"),
}


def _check(name: str, value: Any, rule: _Rule) -> None:
    """A one-line :class:`PolicyError` naming ``name`` and ``value`` unless ``value`` keeps ``rule``."""
    if value is None and rule.optional:
        return
    ok = isinstance(value, (int,) if rule.kind != "real" else (int, float)) and not isinstance(value, bool)
    if ok and isinstance(value, float):
        ok = not math.isnan(value) and (math.isfinite(value) or not rule.finite)
    if ok and rule.op is not None:
        ok = _OPS[rule.op](value, rule.bound)
    if not ok:
        raise PolicyError(f"{name} must be {_describe(rule)}, got {value!r}")


def _describe(rule: _Rule) -> str:
    """The valid values of ``rule`` in words: ``an integer >= 1``, ``>= 0 (whole pixels)``, ``> 0 and finite``."""
    bound = f"{rule.op} {rule.bound:g}" if rule.op is not None else ""
    if rule.kind == "count":
        text = f"an integer {bound}"
    elif rule.kind == "px":
        text = f"{bound} (whole pixels)"
    else:
        text = " and ".join(filter(None, [bound, "finite" if rule.finite else "not nan"]))
    return text + rule.note + (" when set" if rule.optional else "")


#: the names of PolicyConfig's fields, in order
POLICY_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(PolicyConfig))
_MISSING: Any = object()


def policy_field(name: str, default: Any = _MISSING, help: str | None = None) -> Any:
    """A command-config field for the policy setting ``name``, as :class:`PolicyConfig` defines it.

    ``default`` replaces PolicyConfig's default where a command differs on
    purpose; ``help`` replaces its help (rarely: the help is part of the one definition).
    """
    f = next((f for f in dataclasses.fields(PolicyConfig) if f.name == name), None)
    if f is None:
        raise KeyError(f"PolicyConfig has no field {name!r}; fields: {', '.join(POLICY_FIELDS)}")
    value = f.default if default is _MISSING else default
    return field(default=value, metadata={**f.metadata, "help": f.metadata["help"] if help is None else help})


def policy_settings(cfg: Any) -> dict[str, Any]:
    """The policy settings a command config carries (its fields named as PolicyConfig's), by name.

    ``PolicyConfig(**policy_settings(cfg))`` is the policy the command runs.
    """
    names = {f.name for f in dataclasses.fields(cfg)}
    return {name: getattr(cfg, name) for name in POLICY_FIELDS if name in names}
