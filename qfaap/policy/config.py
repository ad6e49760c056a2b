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
from dataclasses import dataclass, field
from typing import Any, Literal

from ..config import precision_field
from ..errors import QfaapError
from ..runtime.precision import check_precision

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
    max_stroke: float = field(default=0.084, metadata={"help": "m: the gripper's full stroke (xArm: 84 mm)"})
    noise_seed: int = field(default=0, metadata={"help": "seed of the noise-sz control patch"})
    clearance_mm: float = field(default=0.0, metadata={
        "help": "gripper clearance: reject grasps whose finger pads come within this many mm of the hand "
                "(0: off; any method)"})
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
    precision: str = precision_field()

    def __post_init__(self) -> None:
        try:
            check_precision(self.precision)
        except QfaapError as exc:
            raise PolicyError(str(exc)) from None
        if isinstance(self.pqgd_iters, bool) or not isinstance(self.pqgd_iters, int) or self.pqgd_iters < 0:
            raise PolicyError(f"pqgd_iters must be an integer >= 0, got {self.pqgd_iters!r}")
        if self.safety_margin_px < 0:
            raise PolicyError(f"safety_margin_px must be >= 0, got {self.safety_margin_px}")
        if self.depth_window < 1:
            raise PolicyError(f"depth_window must be >= 1, got {self.depth_window}")
        if not self.max_stroke > 0:
            raise PolicyError(f"max_stroke must be > 0, got {self.max_stroke}")
        if not self.clearance_mm >= 0:
            raise PolicyError(f"clearance_mm must be >= 0 (0: off), got {self.clearance_mm}")
        if isinstance(self.candidates, bool) or not isinstance(self.candidates, int) or self.candidates < 1:
            raise PolicyError(f"candidates must be an integer >= 1, got {self.candidates!r}")
        if self.candidate_spacing_px < 1:
            raise PolicyError(f"candidate_spacing_px must be >= 1, got {self.candidate_spacing_px}")
        if self.clearance_depth_m is not None and not self.clearance_depth_m > 0:
            raise PolicyError(f"clearance_depth_m must be > 0 m when set, got {self.clearance_depth_m}")
        for name in ("adjacent_height_mm", "adjacent_jump_mm", "adjacent_touch_mm", "min_object_height_mm"):
            if not getattr(self, name) >= 0:
                raise PolicyError(f"{name} must be >= 0, got {getattr(self, name)}")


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
