"""Why a grasp that passed the policy's 3D check came within 10 mm of the hand: where the closest hand point lies.

Re-runs the named trials (same seed and settings as the published runs) with one method, poses the robot end
(gripper, wrist camera, link 6) along the approach, closing and lift as the truth does, and prints the closest
hand point (the robot link that meets it, its pixel in the camera frame, whether it is in view and in the
hand mask) and what the check says of the grasp against the seen hand points and against the same points
extruded down to the table (the hand's hidden walls). A closest point outside the view is one no check on
the camera's image can hold.

    OMP_NUM_THREADS=1 python scripts/probe_unseen_hand.py ch-rate/0/1 ch-rate/5/1
"""

from __future__ import annotations

import argparse

import numpy as np

from qfaap.policy.gripper import hand_hits
from qfaap.policy.reading import read_scene
from qfaap.shipped.registry import shipped_model
from qfaap.sim.robot import LIFT_HEIGHT, PREGRASP_HEIGHT, FreeGripper, _sweep_poses
from qfaap.sim.scene import Scene
from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask

EXTRUDE_STEP_M = 0.003


def extruded(points: np.ndarray, plane) -> np.ndarray:
    """``points`` and copies of them every 3 mm down along the table normal to the table (a solid under the
    seen surface)."""
    if not len(points):
        return points
    height = points @ plane.normal + plane.offset
    up = plane.normal if np.median(height) > 0 else -plane.normal
    height = np.abs(height)
    out = [points] + [points[height > d] - d * up for d in np.arange(EXTRUDE_STEP_M, height.max(), EXTRUDE_STEP_M)]
    return np.concatenate(out)


def closest_hand_point(client, hand_body: int, robot) -> tuple[float, str, np.ndarray]:
    """``(distance m, robot link, world point on the hand)`` over the truth's sweep of the robot end."""
    gripper = FreeGripper(client, wrist=True)
    best = (np.inf, "", np.zeros(3))
    try:
        for p, q in _sweep_poses(np.asarray(robot.position), robot.stroke, PREGRASP_HEIGHT, 0.005, True,
                                 LIFT_HEIGHT):
            gripper.gripper.reset(float(q))
            gripper.teleport(p, robot.yaw)
            for pt in client.getClosestPoints(gripper.body, hand_body, 0.05):
                if pt[8] < best[0]:
                    link = client.getJointInfo(gripper.body, pt[3])[12].decode() if pt[3] >= 0 else "base"
                    best = (float(pt[8]), link, np.asarray(pt[6]))
    finally:
        gripper.remove()
    return best


def probe(ctx: TrialContext, key: str, method: str, seed: int) -> str:
    """One trial's line (module docstring)."""
    protocol, unit, trial = key.split("/")
    task = TrialTask(protocol, int(unit), int(trial), seed)
    with Scene(ctx.size) as sc:
        obs = ctx.observe(sc, task)
        f = obs.frame
        out = ctx.policy.run(f.rgb, f.depth, obs.mask, intrinsics=f.intrinsics, T_base_cam=f.T_world_cam,
                             methods=[method])[method]
        if out.grasp is None or out.robot is None:
            return f"{key}: {method} made no grasp ({out.no_grasp_reason})"
        d, link, world = closest_hand_point(sc.client, obs.hand.body, out.robot)
        seen = f"{int(obs.mask.sum())} hand px in view"
        cam = np.linalg.inv(f.T_world_cam)
        pc = cam[:3, :3] @ world + cam[:3, 3]
        intr = f.intrinsics
        u, v = intr.fx * pc[0] / pc[2] + intr.cx, intr.fy * pc[1] / pc[2] + intr.cy
        in_view = 0 <= u < intr.width and 0 <= v < intr.height
        masked = in_view and bool(obs.mask[int(v), int(u)])
        reading = read_scene(f.depth, obs.mask, f.intrinsics, plane=True, points3d=True)
        cfg = ctx.policy.cfg
        clearance = cfg.safeguard_clearance_mm + cfg.check_margin_mm
        poses = ctx.policy._pose(f.depth, f.intrinsics, f.T_world_cam)(np.asarray(out.grasp)[None])

        def hits(pts, p) -> int:
            return int(hand_hits(pts, p.tcp, p.axes, p.opening_mm, clearance)[0])

        # the pose the policy sends: as posed if that clears the seen hand, else turned half a turn
        # (qfaap.policy.select.hand_clear)
        poses = poses if hits(reading.scene.hand, poses) == 0 else poses.turned()
        counts = [hits(reading.scene.hand, poses), hits(extruded(reading.scene.hand, reading.plane), poses)]
    return (f"{key}: {method} {1000 * d:.1f} mm from the hand ({link}; {seen}); closest hand point at pixel "
            f"({u:.0f}, {v:.0f}), {'in view' if in_view else 'outside the view'}{', in the mask' if masked else ''}; "
            f"check hits: seen {counts[0]}, extruded to the table {counts[1]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trials", nargs="+", help="trial keys as the logs name them (ch-rate/0/1)")
    ap.add_argument("--method", default="recommended")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects-per-scene", type=int, default=10)
    ap.add_argument("--safety-margin-px", type=int, default=0)
    ap.add_argument("--hand-beyond-view-mm", type=float, default=0.0,
                    help="the policy's assumption of a hand that goes on past the view (0: off, the default)")
    args = ap.parse_args(argv)
    model = shipped_model()
    ctx = TrialContext(TrialSettings(str(model.checkpoint), str(model.patch), [args.method],
                                     objects_per_scene=args.objects_per_scene,
                                     policy={"pqgd_iters": 5, "safety_margin_px": args.safety_margin_px,
                                             "hand_beyond_view_mm": args.hand_beyond_view_mm}))
    for key in args.trials:
        print(probe(ctx, key, args.method, args.seed), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
