"""The ``sim-trials`` config (no torch or PyBullet import here, so ``qfaap --help`` stays fast)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..precision import PRECISION_HELP

PROTOCOLS = ("nd-acc", "ch-rate")
#: the policy's methods, as listed in help texts (tests check this equals qfaap.policy.METHODS)
METHOD_NAMES = ("original", "original-sz", "qfaap", "qfaap-nsz", "noise-sz", "adjacent-sz",
                "qfaap-adjacent-sz")


@dataclass
class SimTrialsConfig:
    """``qfaap sim-trials``: the ND-ACC / CH-Rate protocols on the simulated cobot."""

    protocol: str = field(default="nd-acc", metadata={"help": f"protocol: {' or '.join(PROTOCOLS)}"})
    checkpoint: str = field(default="", metadata={"help": "grasp model checkpoint (.pt)"})
    patch: str | None = field(default=None, metadata={"help": "AQP image (.png) or tensor (.pt); needed by qfaap*"})
    methods: list[str] = field(default_factory=lambda: ["original", "original-sz", "qfaap"],
                               metadata={"help": f"methods to compare: {', '.join(METHOD_NAMES)}"})
    pairs: int = field(default=10, metadata={"help": "nd-acc: object pairs (P1 ...)"})
    scenes: int = field(default=10, metadata={"help": "ch-rate: clutter scenes (S1 ...)"})
    objects_per_scene: int = field(default=10, metadata={"help": "ch-rate: objects per clutter scene"})
    trials: int = field(default=10, metadata={"help": "trials per pair / scene"})
    pqgd_iters: int = field(default=5, metadata={"help": "PQGD iterations in the hand"})
    safety_margin_px: int = field(default=0, metadata={"help": "also zero quality this many px around the hand"})
    min_quality: float = field(default=0.2, metadata={"help": "no grasp below this smoothed quality"})
    grasp_depth: float = field(default=0.015, metadata={"help": "m the TCP goes beyond the seen surface"})
    clearance_mm: float = field(default=0.0, metadata={
        "help": "gripper clearance for every method: reject grasps whose finger pads come within this many mm of "
                "the hand mask (0: off)"})
    candidates: int = field(default=20, metadata={"help": "with --clearance-mm: quality peaks tried, best first"})
    candidate_spacing_px: int = field(default=10, metadata={
        "help": "with --clearance-mm: the peaks are maxima of a (2 * this + 1) px window"})
    adjacent_height_mm: float = field(default=5.0, metadata={
        "help": "adjacent-sz: mm above the fitted table plane a pixel must stand"})
    adjacent_jump_mm: float = field(default=8.0, metadata={
        "help": "adjacent-sz: a depth step larger than this (mm) stops the growth from the hand"})
    adjacent_touch_mm: float = field(default=15.0, metadata={
        "help": "adjacent-sz: what stands above the table this close (mm) to the hand touches it"})
    min_object_height_mm: float = field(default=0.0, metadata={
        "help": "every method: only grasp where the surface stands this many mm above the fitted table plane "
                "(0: off)"})
    seed: int = field(default=0, metadata={"help": "seed of layouts and hands (same seed+index = same trial)"})
    workers: int = field(default=1, metadata={"help": "worker processes (0: in this process)"})
    threads: int = field(default=1, metadata={
        "help": "torch threads per worker (more than 1 per core slows PQGD badly on a loaded CPU)"})
    device: str = field(default="auto", metadata={"help": "torch device of the workers"})
    precision: str = field(default="auto", metadata={"help": PRECISION_HELP})
    segmenter: str = field(default="sim", metadata={"help": "hand masks: sim (ground truth), skin or onnx"})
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
