"""scripts/probe_free_oracle.py: refusals grouped by kind, and the two readings of the published ND-ACC trials."""

from __future__ import annotations

import pytest

from helpers import load_script

pytest.importorskip("pybullet")


def test_refusals_are_grouped_by_kind_without_their_numbers():
    probe = load_script("probe_free_oracle")
    assert probe._why("none of 816 grasps on free objects clears the hand by 10 mm (+3) and the scene (800 hit "
                      "the hand, 16 the scene)") == "no grasp clears the hand and the scene"
    assert probe._why("free objects (12 px) but none has a quality above min_quality 0.1 (best 0.05)") == (
        "free pixels, none above min_quality")
    assert probe._why("no free object: no surface off the table and off the hand stands clear of it") == (
        "no free object")


@pytest.mark.slow
def test_the_truths_free_map_grasps_where_the_reading_refuses(capsys):
    # nd-acc/0/2 of the published run: recommended refuses ("no free object") though the blue cross is free by
    # the simulator's 1 cm rule (docs/img/nd_acc_refusal.png); given the truth's free map it grasps it
    probe = load_script("probe_free_oracle")
    from qfaap.shipped.registry import shipped_model
    from qfaap.sim.scene import Scene
    from qfaap.trials.config import SimTrialsConfig, parse_pair_gap_cm
    from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask

    sm = shipped_model()
    ctx = TrialContext(TrialSettings(str(sm.checkpoint), str(sm.patch), ["recommended"], policy={"pqgd_iters": 5},
                                     pair_gap=parse_pair_gap_cm(SimTrialsConfig().pair_gap_cm)))
    with Scene(ctx.size) as sc:
        got = probe.run_trial(ctx, sc, TrialTask("nd-acc", 0, 2, 0))
    assert got == {"reading": "no grasp: no free object", "truth": "free object"}
