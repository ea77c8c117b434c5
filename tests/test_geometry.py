"""Property tests of the geometry conventions (round trips, composition, inverse, sensor frames)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from icenav.core import geometry as G

angle = st.floats(-np.pi + 1e-3, np.pi - 1e-3)
pitch = st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)
coord = st.floats(-100, 100)


@given(angle, pitch, angle)
def test_euler_zyx_round_trip(yaw, p, roll):
    R = G.euler_zyx_to_matrix(yaw, p, roll)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    y2, p2, r2 = G.matrix_to_euler_zyx(R)
    assert np.allclose(G.euler_zyx_to_matrix(y2, p2, r2), R, atol=1e-9)
    assert np.isclose(p2, p, atol=1e-7)


def test_euler_matches_dissertation_eq_18_21():
    # eq. 18-21 on a hand-made rotation: yaw 30, pitch 10, roll -5 degrees
    yaw, p, roll = np.radians([30.0, 10.0, -5.0])
    R = G.rot_z(yaw) @ G.rot_y(p) @ G.rot_x(roll)
    assert np.isclose(np.arctan2(R[2, 1], R[2, 2]), roll)
    assert np.isclose(np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2])), p)
    assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), yaw)
    assert np.allclose(G.matrix_to_euler_zyx(R), (yaw, p, roll))


@given(angle, pitch, angle)
def test_quaternion_round_trip(yaw, p, roll):
    R = G.euler_zyx_to_matrix(yaw, p, roll)
    q = G.matrix_to_quat(R)
    assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0
    assert np.allclose(G.quat_to_matrix(q), R, atol=1e-9)


@settings(max_examples=60)
@given(angle, pitch, angle, coord, coord, coord, angle, pitch, angle, coord, coord, coord)
def test_se3_inverse_and_composition(y1, p1, r1, x1, y_1, z1, y2, p2, r2, x2, y_2, z2):
    A = G.se3(G.euler_zyx_to_matrix(y1, p1, r1), [x1, y_1, z1])
    B = G.se3(G.euler_zyx_to_matrix(y2, p2, r2), [x2, y_2, z2])
    assert np.allclose(G.se3_inverse(A) @ A, np.eye(4), atol=1e-9)
    assert np.allclose(G.se3_inverse(A @ B), G.se3_inverse(B) @ G.se3_inverse(A), atol=1e-8)
    C = A @ B
    assert np.allclose((A @ B) @ G.se3_inverse(B), A, atol=1e-8)
    assert np.allclose(C[:3, 3], A[:3, :3] @ B[:3, 3] + A[:3, 3])


@given(coord, coord, angle, coord, coord, angle)
def test_se2(x1, y1, a1, x2, y2, a2):
    A, B = G.se2(x1, y1, a1), G.se2(x2, y2, a2)
    assert np.allclose(G.se2_inverse(A) @ A, np.eye(3), atol=1e-9)
    x, y, a = G.se2_params(A @ B)
    assert np.isclose(G.wrap_angle(a - (a1 + a2)), 0, atol=1e-9)
    assert np.allclose(G.se2_params(A), (x1, y1, G.wrap_angle(a1)), atol=1e-9) or np.isclose(abs(a1), np.pi)


def test_se3_to_se2_of_planar_pose():
    T = G.se3(G.rot_z(0.3), [1.0, 2.0, 5.0])
    assert np.allclose(G.se3_to_se2_params(T), (1.0, 2.0, 0.3))


def test_camera_frames():
    # forward camera: optical axis body +x, image right starboard, image down body down (eq. 22)
    R = G.rotation_body_camera(0.0)
    assert np.allclose(R[:, 2], [1, 0, 0]) and np.allclose(R[:, 0], [0, 1, 0]) and np.allclose(R[:, 1], [0, 0, 1])
    # up-looking camera (tilt 90): optical axis body -z (the ice is above in FRD)
    Ru = G.rotation_body_camera(np.pi / 2)
    assert np.allclose(Ru[:, 2], [0, 0, -1], atol=1e-12)
    assert np.isclose(np.linalg.det(Ru), 1.0)
    # tilt up by 30 deg: optical axis rises (negative z in FRD)
    Rt = G.rotation_body_camera(np.radians(30))
    assert np.allclose(Rt[:, 2], [np.cos(np.radians(30)), 0, -np.sin(np.radians(30))])


def test_sonar_frame():
    R = G.rotation_body_sonar(np.radians(30))
    assert np.allclose(R[:, 0], [np.cos(np.radians(30)), 0, -0.5])  # boresight up toward the ice
    assert np.allclose(R[:, 1], [0, 1, 0])  # starboard
    T = G.pose_body_sensor(R, (0.6, 0, -0.1))
    assert np.allclose(T[:3, 3], (0.6, 0, -0.1))


@given(angle, st.floats(-1.5, 1.5), angle)
def test_tilt_to_up_is_the_world_up_in_the_body_and_inverts(yaw, p, roll):
    R = G.euler_zyx_to_matrix(yaw, p, roll)
    up = G.tilt_to_up(roll, p)
    assert np.allclose(up, R.T @ [0.0, 0.0, -1.0], atol=1e-12)
    r2, p2 = G.up_to_tilt(3.0 * up)  # any length
    assert np.isclose(p2, p, atol=1e-9) and np.isclose(G.wrap_angle(r2 - roll), 0.0, atol=1e-7)
