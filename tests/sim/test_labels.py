import numpy as np

from qfaap.grasp import rects_to_corners
from qfaap.sim.labels import label_frame, rect_to_grasp
from qfaap.sim.robot import FreeGripper
from qfaap.sim.scene import TABLE_TOP, Scene


def test_box_labels_fit_gripper_and_lift():
    with Scene(size=224) as sc:
        c = sc.client
        centre = sc.view_centre()
        half = [0.035, 0.012, 0.015]
        col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(c.GEOM_BOX, halfExtents=half, rgbaColor=[0.9, 0.3, 0.1, 1])
        box = c.createMultiBody(0.1, col, vis, [centre[0], centre[1], TABLE_TOP + half[2] + 0.001],
                                c.getQuaternionFromEuler([0, 0, 0.4]))
        c.changeDynamics(box, -1, lateralFriction=1.0)
        for _ in range(60):
            c.stepSimulation()
        frame = sc.render()
        table_depth = float(np.median(frame.depth[frame.seg == sc.table]))
        rects = label_frame(frame, [box], table_depth, np.random.default_rng(0))[box]
        assert len(rects) >= 3
        z = frame.depth[frame.seg == box].min()
        openings_m = rects[:, 3] * z / frame.intrinsics.fx
        assert np.all(openings_m <= 0.084)
        # the box is 24 mm across its short side: the opening is that plus clearance
        assert np.all(openings_m > 0.024)
        for cs in rects_to_corners(rects):     # the jaws (p1-p2, p3-p0) lie off the box
            for a, b in ((1, 2), (3, 0)):
                mid = np.round((cs[a] + cs[b]) / 2).astype(int)
                assert frame.seg[mid[1], mid[0]] != box
        g = FreeGripper(c)
        state = c.saveState()
        lifted = 0
        for r in rects[:3]:
            c.restoreState(state)
            pos, yaw, stroke = rect_to_grasp(sc.camera, frame, r, TABLE_TOP)
            lifted += g.try_grasp(pos, yaw, stroke + 0.004, box)
        assert lifted >= 2
