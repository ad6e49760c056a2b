"""The simulated cobot: UF850 + xArm gripper + eye-in-hand D435, objects, a synthetic hand.

Modules (import what you need; nothing here imports PyBullet at package import):

    robot    UF850 URDF (from UFactory's joint origins), IK with an FK check, geared gripper,
             ``Robot.execute_grasp`` (pre-grasp, descend, close, lift; robot-hand contacts),
             ``FreeGripper`` (the labeller's physics check)
    camera   intrinsics, rendering (RGB, z-depth, segmentation), pixel <-> world (Eq. 15-17)
    scene    ``Scene`` (one PyBullet client each), object catalogue and fixed train/novel split,
             seeded single / pair / clutter layouts settled by physics
    hand     the articulated hand, postures, ``place_hand`` touching a chosen object
    segment  ``HandSegmenter``: ``sim`` (ground truth), ``skin`` (OpenCV), ``onnx`` (optional)
    labels   antipodal grasp rectangles from masks and depth; ``rect_to_grasp``
    dataset  ``make_dataset`` behind ``qfaap make-dataset`` (Cornell / OCID layouts)
    randomize  ``Randomization`` (``make-dataset --randomize``): per-scene looks towards real Cornell
    imaging  the pure image-space pieces of that: procedural textures, RGB and depth sensor effects

Every scene is reproducible from ``(seed, index)`` (:func:`qfaap.sim.scene.rng_for`).
"""
