#!/usr/bin/env python3
"""Measure the robot's end (the xArm gripper, the wrist camera's housing, link 6) as slabs, for the policy's 3D check.

The simulator's gripper (PyBullet, the xArm meshes' convex hulls) is posed tool-down at each opening and
probed with rays along the closing axis in 3 mm horizontal bands: per band, the closing-axis interval each
side occupies (``left``: u < 0, ``right``: u > 0) and the jaw-axis interval where it does. The wrist (the
D435 housing and the flange disc of link 6, built from :mod:`qfaap.sim.xarm`'s constants as the robot's URDF
is) does not move with the fingers: it is measured once, apart, so its slabs do not merge with the gripper's.
The frame is the gripper's own, right-handed: ``u`` its y axis (the closing axis), ``v`` its x axis (the
camera's side is +v), ``w`` up the tool axis from the TCP (its -z), so it poses like the robot does at any yaw.
The table goes to ``qfaap/policy/xarm_gripper.json``, which :mod:`qfaap.policy.gripper` reads (it imports no
PyBullet); ``tests/sim/test_gripper_profile.py`` measures two openings and the wrist again and compares.

    python scripts/gripper_profile.py            # rewrites qfaap/policy/xarm_gripper.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from qfaap.fileio import atomic_write_text
from qfaap.sim.xarm import GRIPPER_CLOSED_Q, GRIPPER_MAX_OPENING

OUT = Path(__file__).resolve().parents[1] / "qfaap" / "policy" / "xarm_gripper.json"
#: 0 is the fully closed gripper (GRIPPER_CLOSED_Q, where the truth's closing sweep and lift end), the last the stroke
OPENINGS_MM = [float(o) for o in range(0, round(1000 * GRIPPER_MAX_OPENING), 6)] + [1000.0 * GRIPPER_MAX_OPENING]
BAND_MM = 3.0
W_RANGE_MM = (-24.0, 210.0)      # heights above the TCP (the tool axis, up), in which bands are probed
V_STEP_MM = 1.0                  # jaw-axis spacing of the rays
V_REACH_MM = {"gripper": 60.0, "wrist": 100.0}   # how far out along the jaw axis each part is probed
REACH_MM = 140.0                 # the rays start this far out along the closing axis
Z0 = 1.0                         # the gripper's TCP height while probed (m), clear of everything


def _side(hit_in, hit_out, u_in, u_out, centre_inside):
    """The closing-axis interval of one side: the ray cast inwards finds its outer surface, the ray cast outwards
    from the centre line its inner surface; where that one finds nothing, the side reaches the centre line if
    the centre is inside a hull (``centre_inside``), else the inward hit was a graze and is the interval."""
    if not hit_in.any():
        return None
    inner = np.where(hit_out, u_out, np.where(centre_inside, 0.0, u_in))
    return (float(np.min(np.minimum(u_in, inner)[hit_in])), float(np.max(np.maximum(u_in, inner)[hit_in])), hit_in)


def _centre_inside(client, body: int, probe: int, v_mm: np.ndarray, z: float) -> np.ndarray:
    """Whether the centre line (u = 0) at each jaw position lies inside one of the gripper's hulls."""
    out = np.zeros(len(v_mm), dtype=bool)
    for i, v in enumerate(v_mm):
        client.resetBasePositionAndOrientation(probe, _world(0.0, v, z), [0, 0, 0, 1])
        out[i] = any(pt[8] <= 0.0 for pt in client.getClosestPoints(probe, body, 0.0))
    return out


def _world(u_mm: float, v_mm: float, z: float) -> list[float]:
    """The world point of gripper-frame ``(u, v)`` at height ``z`` with the tool down at yaw 0 (gripper x = world
    x, gripper y = world -y: ``tool_down(0)``)."""
    return [v_mm / 1000.0, -u_mm / 1000.0, z]


def band_slabs(client, body: int, probe: int, w_mm: float, v_reach_mm: float = 60.0) -> dict[str, list[float]]:
    """``{"left": [u_lo, u_hi, v_lo, v_hi], "right": [...]}`` (mm) of ``body`` at height ``w_mm`` above the TCP,
    probed over ``|v| <= v_reach_mm``.

    A side whose hull spans the centre line reads its inner bound as 0.
    """
    vs = np.arange(-v_reach_mm, v_reach_mm + 1e-9, V_STEP_MM)
    z = Z0 + w_mm / 1000.0
    starts, ends, u_start, u_end = [], [], [], []
    for v in vs:   # per jaw position: left inwards, left outwards, right inwards, right outwards
        for u0, u1 in ((-REACH_MM, 0.0), (0.0, -REACH_MM), (REACH_MM, 0.0), (0.0, REACH_MM)):
            starts.append(_world(u0, v, z))
            ends.append(_world(u1, v, z))
            u_start.append(u0)
            u_end.append(u1)
    res = client.rayTestBatch(starts, ends)
    frac = np.array([r[2] for r in res]).reshape(len(vs), 4)
    hit = np.array([r[0] == body for r in res]).reshape(len(vs), 4) & (frac > 1e-6)
    u0 = np.array(u_start).reshape(len(vs), 4)
    u1 = np.array(u_end).reshape(len(vs), 4)
    u = u0 + frac * (u1 - u0)
    out = {}
    grazed = (hit[:, 0] & ~hit[:, 1]) | (hit[:, 2] & ~hit[:, 3])
    inside = np.zeros(len(vs), dtype=bool)
    if grazed.any():
        inside[grazed] = _centre_inside(client, body, probe, vs[grazed], z)
    for name, (a, b) in (("left", (0, 1)), ("right", (2, 3))):
        side = _side(hit[:, a], hit[:, b], u[:, a], u[:, b], inside)
        if side is not None:
            lo, hi, ok = side
            out[name] = [round(lo, 1), round(hi, 1), round(float(vs[ok].min()), 1), round(float(vs[ok].max()), 1)]
    return out


def _band_rows(client, body: int, probe: int, bands: list[float], v_reach_mm: float) -> list[dict]:
    """Per band ``[w, w + BAND_MM)``: its bottom, middle and top probed and united, per side."""
    rows = []
    for w in bands:
        probes = [band_slabs(client, body, probe, w + f * BAND_MM, v_reach_mm) for f in (0.0, 0.5, 1.0)]
        rows.append({side: [min(p[side][0] for p in probes if side in p),
                            max(p[side][1] for p in probes if side in p),
                            min(p[side][2] for p in probes if side in p),
                            max(p[side][3] for p in probes if side in p)]
                     for side in ("left", "right") if any(side in p for p in probes)})
    return rows


def wrist_body(client) -> int:
    """The wrist alone, tool down at yaw 0 with its TCP at height :data:`Z0`: the camera housing and link 6's
    flange disc from :mod:`qfaap.sim.xarm`, where the robot's URDF puts them (the flange is the gripper base)."""
    import pybullet as pb

    from qfaap.sim.xarm import CAMERA_BODY_SIZE, FLANGE_DISC, TCP_OFFSET, camera_body_centre, tool_down

    R = tool_down(0.0)
    flange = np.array([0.0, 0.0, Z0]) - R @ np.array([0.0, 0.0, TCP_OFFSET])
    radius, length, disc_z = FLANGE_DISC
    box = client.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in CAMERA_BODY_SIZE])
    disc = client.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=length)
    # a base too small to be hit, with the two parts as fixed links in the flange's pose
    return client.createMultiBody(
        0, client.createCollisionShape(pb.GEOM_SPHERE, radius=1e-5), -1, flange.tolist(), [0, 0, 0, 1],
        linkMasses=[0, 0], linkCollisionShapeIndices=[box, disc], linkVisualShapeIndices=[-1, -1],
        linkPositions=[(R @ camera_body_centre()).tolist(), (R @ np.array([0.0, 0.0, disc_z])).tolist()],
        linkOrientations=[[1, 0, 0, 0], [1, 0, 0, 0]],   # Rx(pi): the flange frame's orientation, tool down
        linkInertialFramePositions=[[0, 0, 0]] * 2, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
        linkParentIndices=[0, 0], linkJointTypes=[pb.JOINT_FIXED] * 2, linkJointAxis=[[0, 0, 1]] * 2)


def measure(openings_mm=OPENINGS_MM, *, wrist: bool = True) -> dict:
    """The whole table: bands, openings and, per opening and band, the two sides' slabs; and the wrist's."""
    import pybullet as pb
    import pybullet_utils.bullet_client as bc

    from qfaap.sim.robot import FreeGripper, opening_to_q

    client = bc.BulletClient(connection_mode=pb.DIRECT)
    try:
        g = FreeGripper(client)
        probe = client.createMultiBody(0, client.createCollisionShape(pb.GEOM_SPHERE, radius=1e-4),
                                       basePosition=[0, 0, -1])
        bands = list(np.arange(W_RANGE_MM[0], W_RANGE_MM[1] + 1e-9, BAND_MM))
        table = []
        for o in openings_mm:
            g.gripper.reset(GRIPPER_CLOSED_Q if o == 0 else opening_to_q(o / 1000.0))
            g.teleport([0.0, 0.0, Z0], 0.0)
            table.append(_band_rows(client, g.body, probe, bands, V_REACH_MM["gripper"]))
        g.remove()
        wrist_rows = _band_rows(client, wrist_body(client), probe, bands, V_REACH_MM["wrist"]) if wrist else None
    finally:
        client.disconnect()
    out = {"format": "qfaap-gripper-slabs/2",
           "gripper": "xArm gripper (pybullet_data xarm_gripper meshes); wrist: D435 housing and link 6 (qfaap.sim.xarm)",
           "frame": "the gripper's own, right-handed: u its y axis (closing), v its x axis (the camera on +v), "
                    "w up the tool axis from the TCP; mm",
           "band_mm": BAND_MM, "bands_mm": [round(b, 1) for b in bands], "openings_mm": list(openings_mm),
           "slabs": table}
    if wrist_rows is not None:
        out["wrist"] = wrist_rows
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    data = measure()
    atomic_write_text(args.out, json.dumps(data, separators=(",", ":")) + "\n")
    print(f"{args.out}: {len(data['openings_mm'])} openings x {len(data['bands_mm'])} bands")
    return 0


if __name__ == "__main__":
    sys.exit(main())
