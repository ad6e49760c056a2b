"""qfaap (engineers: read CONTRIBUTING.md at the repo root first: shared interfaces, rules).

qfaap: Quality-focused Active Adversarial Policy for safe grasping near people.

Modules, one concept each:
    grasp     grasp rectangles, label maps, decoding
    metrics   O-ACC (rectangle metric) and Q-ACC
    data      Cornell / Jacquard / OCID loaders on one pipeline
    models    the grasp-model zoo (``create_model``)
    aqp       Adversarial Quality Patch placement and loss
    pqgd      Projected Quality Gradient Descent
    policy    the QFAAP grasp policy
    sim       the PyBullet cobot, camera and synthetic hand
    cli       the ``qfaap`` command line
"""

__version__ = "0.1.0"
