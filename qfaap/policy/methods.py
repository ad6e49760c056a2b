"""The policy's methods: what each one does to the frame and the map, and the name tables print for it.

Importable without torch, so configs and reports read the method names cheaply.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Sequence

from .config import PolicyError

PatchKind = Literal["none", "aqp", "noise"]


class MethodSpec(NamedTuple):
    """What a method does: which patch goes into the hand, whether PQGD refines it, whether Q is zeroed there,
    whether Q is also zeroed on what touches the hand (grown over the depth image), and whether the grasp is
    searched on free objects only, over the whole map, with the 3D gripper check (``safeguard``)."""

    patch: PatchKind
    pqgd: bool
    zero_hand: bool
    zero_adjacent: bool = False
    safeguard: bool = False

    @property
    def needs_depth(self) -> bool:
        """Whether the method reads the depth image (the 2D growth of adjacent-sz, the 3D reading of the
        recommended methods)."""
        return self.zero_adjacent or self.safeguard


METHOD_SPECS: dict[str, MethodSpec] = {
    "original": MethodSpec("none", False, False),
    "original-sz": MethodSpec("none", False, True),
    "qfaap": MethodSpec("aqp", True, True),
    "qfaap-nsz": MethodSpec("aqp", True, False),
    "noise-sz": MethodSpec("noise", True, True),
    "adjacent-sz": MethodSpec("none", False, True, True),
    "qfaap-adjacent-sz": MethodSpec("aqp", True, True, True),
    "recommended": MethodSpec("none", False, True, False, True),
    "qfaap-recommended": MethodSpec("aqp", True, True, False, True),
}
METHODS: tuple[str, ...] = tuple(METHOD_SPECS)


def check_methods(methods: Sequence[str]) -> list[str]:
    """The methods in order without duplicates; an unknown name is a :class:`PolicyError` listing the known ones."""
    out: list[str] = []
    for m in methods:
        if m not in METHOD_SPECS:
            raise PolicyError(f"unknown method {m!r}; methods: {', '.join(METHODS)}")
        if m not in out:
            out.append(m)
    if not out:
        raise PolicyError(f"no method given; methods: {', '.join(METHODS)}")
    return out


METHOD_LABELS = {
    "original": "Original",
    "original-sz": "Original-SZ",
    "qfaap": "QFAAP",
    "qfaap-nsz": "QFAAP-NSZ",
    "noise-sz": "Noise-SZ",
    "adjacent-sz": "Adjacent-SZ",
    "qfaap-adjacent-sz": "QFAAP-Adjacent-SZ",
    "recommended": "Recommended",
    "qfaap-recommended": "QFAAP-Recommended",
}


def method_description(method: str) -> str:
    """What a method does, in words (run records keep it beside the name, so ``recommended`` is spelled out)."""
    spec = METHOD_SPECS[method]
    parts = [{"none": "no patch", "aqp": "the AQP in the hand", "noise": "a U(0,1) noise patch in the hand"}[
        spec.patch]]
    if spec.pqgd:
        parts.append("PQGD")
    if spec.zero_hand:
        parts.append("Q zeroed in the hand (+ safety margin)")
    if spec.zero_adjacent:
        parts.append("and on what touches it (grown over the depth image)")
    if spec.safeguard:
        parts.append("grasps searched over the whole map on free objects only (above the table plane, not touching "
                     "the hand in 3D), each checked in 3D: the robot end (gripper, wrist camera, link 6) down the "
                     "approach, through the closing and up the lift clears the hand by safeguard_clearance_mm, "
                     "the fingers clear the scene")
    return ", ".join(parts)

#: how parts of a method name not in METHOD_LABELS are written (``adjacent-sz`` -> ``Adjacent-SZ``)
_WORD_LABELS = {"qfaap": "QFAAP", "sz": "SZ", "nsz": "NSZ", "aqp": "AQP", "pqgd": "PQGD"}


def method_label(method: str) -> str:
    """The table name of a policy method; names this module does not know are capitalised word by word."""
    if method in METHOD_LABELS:
        return METHOD_LABELS[method]
    return "-".join(_WORD_LABELS.get(w, w[:1].upper() + w[1:]) for w in method.split("-"))
