"""The attack side of QFAAP: the Adversarial Quality Patch, PQGD, and how they are scored.

    patch     the AQP as an image: placement, pasting (Eq. 11), PNG / tensor files
    loss      the AQP objective (Eq. 5-8) and the neighbourhood term (SPEC §13)
    masks     procedural hand silhouettes touching an object, for training and scoring patches
    pqgd      Projected Quality Gradient Descent (Eq. 12-13)
    config    AQPConfig: the settings of an AQP optimisation (importable without torch)
    optimize  optimize_aqp: the AQP optimiser against a frozen model
    scoring   the scoring pass that the optimiser and the evaluation share (Q-ACC, O-ACC, speed)
    evaluate  the paper's Tables I-VII on a held-out split (``qfaap eval``)
    ceiling   white-box ceilings: how far any change of the hand's pixels can move the best grasp

The notebook faces are :mod:`qfaap.aqp`, :mod:`qfaap.pqgd` and :mod:`qfaap.evaluate`.
"""
