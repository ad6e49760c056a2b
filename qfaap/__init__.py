"""qfaap: Quality-focused Active Adversarial Policy for safe grasping near people.

Modules, one concept each:
    grasp     grasp rectangles, label maps, decoding
    metrics   O-ACC (rectangle metric) and Q-ACC
    data      Cornell / Jacquard / OCID loaders on one pipeline
    models    the grasp-model zoo (``create_model``)
    train     the training loop
    aqp       Adversarial Quality Patch placement and loss
    masks     procedural hand silhouettes for patch placement
    pqgd      Projected Quality Gradient Descent
    precision fp32 / bf16 autocast of the network passes (``auto``: from the hardware)
    policy    the QFAAP grasp policy
    sim       the PyBullet cobot, camera and synthetic hand
    trials    the ND-ACC and CH-Rate protocols, their tables, statistics and reports
    plots     figures drawn with OpenCV
    cli       the ``qfaap`` command line
"""

__version__ = "0.1.0"
