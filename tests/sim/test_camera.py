import numpy as np
import pytest

from qfaap.sim.camera import Camera, Intrinsics
from qfaap.sim.scene import TABLE_TOP, Scene


def test_intrinsics_centred():
    K = Intrinsics.centred(224).K
    assert K[0, 0] == K[1, 1] == 612.0
    assert K[0, 2] == K[1, 2] == 111.5


def test_deproject_inverts_project():
    cam = Camera(224)
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.9]
    pts = np.array([[0.12, -0.21, 0.3], [0.05, -0.15, 0.25]])
    uvz = cam.world_to_pixel(pts, T)
    back = cam.pixel_to_world(uvz[:, 0], uvz[:, 1], uvz[:, 2], T)
    np.testing.assert_allclose(back, pts, atol=1e-12)


def test_marker_pixel_and_back_projection():
    with Scene(size=224) as sc:
        c = sc.client
        centre = sc.view_centre()
        half = [0.006, 0.006, 0.002]
        markers = []
        for dx, dy in [(0.0, 0.0), (0.06, -0.04), (-0.07, 0.05), (0.03, 0.08)]:
            vis = c.createVisualShape(c.GEOM_BOX, halfExtents=half, rgbaColor=[1, 0, 0, 1])
            col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half)
            top = np.array([centre[0] + dx, centre[1] + dy, TABLE_TOP + 2 * half[2]])
            markers.append((c.createMultiBody(0, col, vis, (top - [0, 0, half[2]]).tolist()), top))
        frame = sc.render()
        T = frame.T_world_cam
        for body, top in markers:
            rows, cols = np.nonzero(frame.seg == body)
            assert rows.size > 20
            u_hat, v_hat, _ = sc.camera.world_to_pixel(top, T)
            assert abs(cols.mean() - u_hat) < 1.0 and abs(rows.mean() - v_hat) < 1.0
            z = float(np.median(frame.depth[rows, cols]))
            p = sc.camera.pixel_to_world(cols.mean(), rows.mean(), z, T)
            assert np.linalg.norm(p - top) < 0.002


def test_depth_is_z_depth_of_the_table():
    with Scene(size=64) as sc:
        frame = sc.render()
        cam_z = frame.T_world_cam[2, 3]
        assert np.allclose(frame.depth, cam_z - TABLE_TOP, atol=1e-4)   # flat table, camera looking down


def test_grasp_to_world_yaw_and_stroke():
    cam = Camera(224)
    from qfaap.sim.scene import observation_camera_pose
    T = observation_camera_pose()
    # image x (u) is world -y here, so a horizontal grasp (angle 0) closes along world y: yaw 0
    pos, yaw, stroke = cam.grasp_to_world(111.5, 111.5, 0.0, 61.2, 0.6, T)
    assert yaw == pytest.approx(0.0, abs=1e-9)
    assert stroke == pytest.approx(0.06)
    _, yaw90, _ = cam.grasp_to_world(111.5, 111.5, np.pi / 2, 61.2, 0.6, T)
    assert abs(abs(yaw90 - yaw) - np.pi / 2) < 1e-9
