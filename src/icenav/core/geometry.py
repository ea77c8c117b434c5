"""Rigid-body geometry: SE(3), SE(2), ZYX Euler angles, quaternions, sensor frames.

This module owns the frame conventions of DESIGN.md section 3; nothing else re-derives them.

- World: local NED (x north, y east, z down).  Body: FRD (x forward, y starboard, z down).
- Euler angles are ZYX (yaw psi, pitch theta, roll phi): ``R = Rz(psi) Ry(theta) Rx(phi)``, and the
  inverse follows the dissertation's eq. 18-21.
- Camera frame: OpenCV (x right, y down, z optical axis).  Sonar frame: x boresight, y starboard,
  z completing a right-handed frame (down when the tilt is zero).
- A pose ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in frame b to frame a
  (``p_a = T_a_b @ p_b``); a trajectory holds ``T_world_body``.

All functions are pure numpy and accept single poses; ``*_batch`` variants take stacks.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "euler_zyx_to_matrix",
    "matrix_to_euler_zyx",
    "tilt_to_up",
    "up_to_tilt",
    "quat_to_matrix",
    "matrix_to_quat",
    "se3",
    "se3_inverse",
    "se3_rotation",
    "se3_translation",
    "se2",
    "se2_inverse",
    "se2_params",
    "se3_to_se2_params",
    "wrap_angle",
    "R_BODY_CAMERA_FORWARD",
    "R_IMAGE_TO_VEHICLE",
    "rotation_body_camera",
    "rotation_body_sonar",
    "pose_body_sensor",
    "project_to_so3",
]


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_rows(yaw: float, pitch: float, roll: float) -> list[list[float]]:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (body to world for a vehicle attitude), multiplied
    out, as nested lists of floats (for code that works on Python floats)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def euler_zyx_to_matrix(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (body to world for a vehicle attitude)."""
    return np.array(euler_zyx_rows(yaw, pitch, roll))


def matrix_to_euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a rotation matrix, dissertation eq. 18-21.

    ``roll = atan2(r32, r33)``, ``pitch = atan2(-r31, sqrt(r32^2 + r33^2))``,
    ``yaw = atan2(r21, r11)`` (1-based indices as in the text).
    """
    r = np.asarray(R, dtype=float)[:3, :3].tolist()
    roll = math.atan2(r[2][1], r[2][2])
    pitch = math.atan2(-r[2][0], math.hypot(r[2][1], r[2][2]))
    yaw = math.atan2(r[1][0], r[0][0])
    return yaw, pitch, roll


def tilt_to_up(roll: float, pitch: float) -> np.ndarray:
    """The world's up, (0, 0, -1) in the z-down world, as a body of this roll and pitch sees it (minus
    the third row of ``euler_zyx_to_matrix``; yaw does not enter)."""
    cp = math.cos(pitch)
    return np.array([math.sin(pitch), -cp * math.sin(roll), -cp * math.cos(roll)])


def up_to_tilt(up) -> tuple[float, float]:
    """(roll, pitch) of a body that sees the world's up along ``up`` (any length): ``tilt_to_up``'s inverse."""
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    return math.atan2(-u[1], -u[2]), math.asin(min(1.0, max(-1.0, float(u[0]))))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion given as (qx, qy, qz, qw) (TUM order); normalises it."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion (qx, qy, qz, qw) with qw >= 0 of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD), for re-orthonormalising accumulated products."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def se3_inverse(T: np.ndarray) -> np.ndarray:
    R = T[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def se3_rotation(T: np.ndarray) -> np.ndarray:
    return np.asarray(T)[:3, :3]


def se3_translation(T: np.ndarray) -> np.ndarray:
    return np.asarray(T)[:3, 3]


def wrap_angle(a):
    """Wrap angle(s) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def se2(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def se2_inverse(T: np.ndarray) -> np.ndarray:
    R = T[:2, :2]
    Ti = np.eye(3)
    Ti[:2, :2] = R.T
    Ti[:2, 2] = -R.T @ T[:2, 2]
    return Ti


def se2_params(T: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of an SE(2) matrix."""
    return float(T[0, 2]), float(T[1, 2]), float(np.arctan2(T[1, 0], T[0, 0]))


def se2_log(x: float, y: float, yaw: float) -> np.ndarray:
    """The twist (vx, vy, omega) whose exponential is the motion (x, y, yaw): the constant body
    velocity (times the duration) that moves a body by (x, y) while it turns by yaw.  The inverse of
    the exponential's left Jacobian is (yaw/2) [[cot(yaw/2), 1], [-1, cot(yaw/2)]]."""
    h = 0.5 * float(yaw)
    a = h / math.tan(h) if abs(h) > 1e-9 else 1.0 - h * h / 3.0
    return np.array([a * x + h * y, a * y - h * x, float(yaw)])


def se2_exp(twist) -> np.ndarray:
    """(x, y, yaw) reached from the identity at the constant body twist (vx, vy, omega): the
    translation is V(omega) (vx, vy), V = [[s, c - 1], [1 - c, s]] / omega."""
    vx, vy, w = (float(a) for a in twist)
    if abs(w) < 1e-9:
        return np.array([vx - 0.5 * w * vy, vy + 0.5 * w * vx, w])
    s, c = math.sin(w), math.cos(w)
    return np.array([(s * vx + (c - 1.0) * vy) / w, ((1.0 - c) * vx + s * vy) / w, w])


def se3_to_se2_params(T: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of an SE(3) pose: its horizontal translation and ZYX yaw."""
    yaw, _, _ = matrix_to_euler_zyx(T[:3, :3])
    return float(T[0, 3]), float(T[1, 3]), yaw


# --- sensor frames -------------------------------------------------------------------------------

#: Columns are the camera axes (x right, y down, z optical) in body FRD for a forward camera at zero
#: tilt: optical axis = body x, image right = starboard, image down = body down.  Its transpose is the
#: dissertation's ``R_image2vehicle`` (eq. 22) read as camera->vehicle: camera z -> vehicle x,
#: camera x -> vehicle y, camera y -> vehicle z.
R_BODY_CAMERA_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
R_IMAGE_TO_VEHICLE = R_BODY_CAMERA_FORWARD


def rotation_body_camera(tilt: float) -> np.ndarray:
    """Camera-to-body rotation for a camera looking forward, tilted up by ``tilt`` radians.

    ``tilt = 0`` is the forward camera; ``tilt = pi/2`` the up-looking camera (optical axis = body -z,
    image down = body forward).  Tilting up is a positive rotation about the body y axis (it takes
    body x toward -z, i.e. up in FRD; dissertation eq. 23 applied in the body frame).
    """
    return rot_y(tilt) @ R_BODY_CAMERA_FORWARD


def rotation_body_sonar(tilt: float) -> np.ndarray:
    """Sonar-to-body rotation: sonar x = boresight tilted up by ``tilt``, sonar y = body starboard."""
    return rot_y(tilt)


def pose_body_sensor(rotation: np.ndarray, position) -> np.ndarray:
    """``T_body_sensor`` from a sensor-to-body rotation and the sensor's lever arm in the body frame."""
    return se3(rotation, position)
