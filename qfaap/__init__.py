"""qfaap: Quality-focused Active Adversarial Policy for safe grasping near people.

The rooms, from the bottom up:
    grasp, quality, metrics   rectangles and decoding; masked quality statistics; O-ACC and Q-ACC
    data                      Cornell / Jacquard / OCID loaders on one pipeline
    models                    the grasp-model zoo (``create_model``), checkpoints, published weights
    runtime                   device, fp32 / bf16 precision, torchrun, compilation
    training                  the training loop
    attack                    the AQP, PQGD, their scoring and the paper's tables (faces: aqp, pqgd, evaluate)
    policy                    the QFAAP grasp policy and its safeguards
    sim, trials               the PyBullet cobot; the ND-ACC and CH-Rate protocols
    shipped                   the models shipped with qfaap and their cards
    cli                       the ``qfaap`` command line
"""

__version__ = "0.1.0"
