#!/usr/bin/env python3
"""Measure the xArm gripper's collision shapes as slabs, for the policy's 3D collision check.

The simulator's gripper (PyBullet, the xArm meshes' convex hulls) is posed tool-down at each opening and
probed with rays along the closing axis in 3 mm horizontal bands: per band, the closing-axis interval each
side occupies (``left``: u < 0, ``right``: u > 0) and the jaw-axis interval where it does. The table goes to
``qfaap/policy/xarm_gripper.json``, which :mod:`qfaap.policy.gripper` reads (it imports no PyBullet);
``tests/sim/test_gripper_profile.py`` measures two openings again and compares.

    python scripts/gripper_profile.py            # rewrites qfaap/policy/xarm_gripper.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from qfaap.fileio import atomic_write_text

OUT = Path(__file__).resolve().parents[1] / "qfaap" / "policy" / "xarm_gripper.json"
OPENINGS_MM = [float(o) for o in range(0, 85, 6)] + [84.0]
BAND_MM = 3.0
W_RANGE_MM = (-24.0, 210.0)      # heights above the TCP (the tool axis, up), in which bands are probed
V_STEP_MM = 1.0                  # jaw-axis spacing of the rays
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
        client.resetBasePositionAndOrientation(probe, [v / 1000.0, 0.0, z], [0, 0, 0, 1])
        out[i] = any(pt[8] <= 0.0 for pt in client.getClosestPoints(probe, body, 0.0))
    return out


def band_slabs(client, body: int, probe: int, w_mm: float) -> dict[str, list[float]]:
    """``{"left": [u_lo, u_hi, v_lo, v_hi], "right": [...]}`` (mm) of the gripper at height ``w_mm`` above the TCP.

    A side whose hull spans the centre line reads its inner bound as 0.
    """
    vs = np.arange(-60.0, 60.0 + 1e-9, V_STEP_MM)
    z = Z0 + w_mm / 1000.0
    starts, ends = [], []
    for v in vs:   # per jaw position: left inwards, left outwards, right inwards, right outwards
        for u0, u1 in ((-REACH_MM, 0.0), (0.0, -REACH_MM), (REACH_MM, 0.0), (0.0, REACH_MM)):
            starts.append([v / 1000.0, u0 / 1000.0, z])
            ends.append([v / 1000.0, u1 / 1000.0, z])
    res = client.rayTestBatch(starts, ends)
    frac = np.array([r[2] for r in res]).reshape(len(vs), 4)
    hit = np.array([r[0] == body for r in res]).reshape(len(vs), 4) & (frac > 1e-6)
    u0 = np.array(starts)[:, 1].reshape(len(vs), 4) * 1000.0
    u1 = np.array(ends)[:, 1].reshape(len(vs), 4) * 1000.0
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


def measure(openings_mm=OPENINGS_MM) -> dict:
    """The whole table: bands, openings and, per opening and band, the two sides' slabs."""
    import pybullet as pb
    import pybullet_utils.bullet_client as bc

    from qfaap.sim.robot import FreeGripper

    client = bc.BulletClient(connection_mode=pb.DIRECT)
    try:
        g = FreeGripper(client)
        probe = client.createMultiBody(0, client.createCollisionShape(pb.GEOM_SPHERE, radius=1e-4),
                                       basePosition=[0, 0, -1])
        bands = list(np.arange(W_RANGE_MM[0], W_RANGE_MM[1] + 1e-9, BAND_MM))
        table = []
        for o in openings_mm:
            g.gripper.reset_opening(o / 1000.0)
            g.teleport([0.0, 0.0, Z0], 0.0)   # yaw 0: the fingers close along world y, the jaws lie along x
            # a band is [w, w + BAND_MM): probe its bottom, middle and top and keep the union
            rows = []
            for w in bands:
                probes = [band_slabs(client, g.body, probe, w + f * BAND_MM) for f in (0.0, 0.5, 1.0)]
                rows.append({side: [min(p[side][0] for p in probes if side in p),
                                    max(p[side][1] for p in probes if side in p),
                                    min(p[side][2] for p in probes if side in p),
                                    max(p[side][3] for p in probes if side in p)]
                             for side in ("left", "right") if any(side in p for p in probes)})
            table.append(rows)
    finally:
        client.disconnect()
    return {"format": "qfaap-gripper-slabs/1", "gripper": "xArm gripper (pybullet_data xarm_gripper meshes)",
            "frame": "u: closing axis, v: jaw axis, w: tool axis up from the TCP; mm",
            "band_mm": BAND_MM, "bands_mm": [round(b, 1) for b in bands], "openings_mm": list(openings_mm),
            "slabs": table}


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
