"""The ``sim-trials`` config (no torch or PyBullet import here, so ``qfaap --help`` stays fast)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import DEVICE_HELP, checkpoint_field, device_field, patch_field, threads_field
from ..errors import ConfigError
from ..policy.config import policy_field
from ..policy.methods import METHODS

PROTOCOLS = ("nd-acc", "ch-rate")
#: the policy's methods, as listed in help texts: qfaap.policy.methods.METHODS itself (torch-free)
METHOD_NAMES = METHODS
#: nd-acc's default free gap between the pair's objects (cm): see docs/sim-trials.md ("The pair layout")
DEFAULT_PAIR_GAP_CM = 10.0
#: how --pair-gap-cm names the old layout (pairs 6-11 cm centre to centre, whatever their sizes)
PAIR_GAP_OFF = ("none", "centres")


def parse_pair_gap_cm(value) -> float | None:
    """``--pair-gap-cm`` as a gap in metres: a number of cm >= 0 (at most 12), or None for ``none`` /
    ``centres`` / an empty value (the old centre-distance layout). Anything else is a one-line ConfigError."""
    if value is None or (isinstance(value, str) and value.strip().lower() in PAIR_GAP_OFF + ("",)):
        return None
    try:
        if isinstance(value, bool):
            raise ValueError
        cm = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"--pair-gap-cm {value!r} must be a number of cm >= 0 or 'none' (the 6-11 cm "
                          "centre-distance layout)") from None
    if not 0.0 <= cm <= 12.0:
        raise ConfigError(f"--pair-gap-cm must be within 0-12 cm (the pair must fit the camera's view), got {cm:g}; "
                          "'none' for the 6-11 cm centre-distance layout")
    return cm / 100.0


@dataclass
class SimTrialsConfig:
    """``qfaap sim-trials``: the ND-ACC / CH-Rate protocols on the simulated cobot."""

    protocol: str = field(default="nd-acc", metadata={"help": f"protocol: {' or '.join(PROTOCOLS)}"})
    checkpoint: str = checkpoint_field()
    patch: str | None = patch_field(None, "AQP image (.png) or tensor (.pt); needed by qfaap*")
    methods: list[str] = field(default_factory=lambda: ["original", "original-sz", "qfaap"],
                               metadata={"help": f"methods to compare: {', '.join(METHOD_NAMES)}"})
    pairs: int = field(default=10, metadata={"help": "nd-acc: object pairs (P1 ...)"})
    # float | str | None: a number of cm, or 'none' (the CLI reads a string; parse_pair_gap_cm checks it)
    pair_gap_cm: float | str | None = field(default=DEFAULT_PAIR_GAP_CM, metadata={
        "help": f"nd-acc: free gap between the pair's objects in cm (0-12; default {DEFAULT_PAIR_GAP_CM:g}), or "
                "'none' for the old layout (6-11 cm centre to centre)"})
    scenes: int = field(default=10, metadata={"help": "ch-rate: clutter scenes (S1 ...)"})
    objects_per_scene: int = field(default=10, metadata={"help": "ch-rate: objects per clutter scene"})
    trials: int = field(default=10, metadata={"help": "trials per pair / scene"})
    # the policy's settings: one definition each, in qfaap.policy.config (defaults and help from PolicyConfig)
    pqgd_iters: int = policy_field("pqgd_iters")
    safety_margin_px: int = policy_field("safety_margin_px")
    min_quality: float = policy_field("min_quality")
    # sim-trials has always run 15 mm (PolicyConfig: 10 mm); run.json of existing runs records it
    grasp_depth: float = policy_field("grasp_depth", 0.015)
    clearance_mm: float = policy_field("clearance_mm")
    clearance_check: Literal["box", "pads"] = policy_field("clearance_check")
    candidates: int = policy_field("candidates")
    candidate_spacing_px: int = policy_field("candidate_spacing_px")
    adjacent_height_mm: float = policy_field("adjacent_height_mm")
    adjacent_jump_mm: float = policy_field("adjacent_jump_mm")
    adjacent_touch_mm: float = policy_field("adjacent_touch_mm")
    min_object_height_mm: float = policy_field("min_object_height_mm")
    safeguard_clearance_mm: float = policy_field("safeguard_clearance_mm")
    safeguard_object_height_mm: float = policy_field("safeguard_object_height_mm")
    safeguard_touch_mm: float = policy_field("safeguard_touch_mm")
    safeguard_gap_mm: float = policy_field("safeguard_gap_mm")
    check_margin_mm: float = policy_field("check_margin_mm")
    hand_beyond_view_mm: float = policy_field("hand_beyond_view_mm")
    scene_share: float = policy_field("scene_share")
    search_limit: int = policy_field("search_limit")
    wrist_turn: bool = policy_field("wrist_turn")
    seed: int = field(default=0, metadata={"help": "seed of layouts and hands (same seed+index = same trial)"})
    workers: int = field(default=1, metadata={"help": "worker processes (0: in this process)"})
    threads: int = threads_field(1, "torch threads per worker (more than 1 per core slows PQGD badly on a loaded CPU)")
    device: str = device_field(f"torch device of the workers: {DEVICE_HELP}")
    precision: str = policy_field("precision")
    compile: bool = policy_field("compile")
    segmenter: str = field(default="sim", metadata={
        "help": "hand masks: sim (ground truth), person (what reaches in above the table, as on a real camera), "
                "skin or onnx"})
    onnx_model: str | None = field(default=None, metadata={"help": "ONNX hand-segmentation model (--segmenter onnx)"})
    save_frames: int = field(default=0, metadata={"help": "write Fig. 9/10-like pictures of the first K trials"})
    out: str | None = field(default=None, metadata={"help": "run folder (default runs/sim-trials/<protocol>-<time>)"})
    resume: bool = field(default=False, metadata={"help": "continue the run in --out, skipping finished trials"})
    retry_errors: bool = field(default=False, metadata={"help": "with --resume: run errored trials again"})
    trial_timeout: float = field(default=900.0, metadata={"help": "s before a trial's worker is killed (error)"})
    shard: str | None = field(default=None, metadata={
        "help": "I/N: run only the trials whose index i has i %% N == I (I from 0, as SLURM_ARRAY_TASK_ID with "
                "--array=0-(N-1) or Kubernetes' JOB_COMPLETION_INDEX); join the shards with --merge"})
    merge: list[str] | None = field(default=None, metadata={
        "help": "RUN_DIR ...: join these runs' (shards') trials into --out instead of running trials"})
