"""The camera's periodic motion (Section II-B) and its realisation by the arm.

The paper's manipulator keeps "periodic rotating and tilting" while the camera
records.  Here the camera orbits a pivot point on the table (the object's
centre) at a fixed distance: its optical axis, tilted from the vertical by a
constant ``tilt_deg``, precesses once per period, while the camera rolls about
its optical axis by ``yaw_deg * sin(phase)``.  The pivot stays at the image
centre, so the object stays in view and image motion stays small.

Camera poses -> joint angles by damped-least-squares IK on pinocchio's model
of the same MJCF file MuJoCo simulates (``sim/assets/ur5/ur5.xml``).

Poses are world-from-camera 4x4 matrices in OpenCV camera axes (x right,
y down, z forward); see :mod:`evgrasp.camera`.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = ["camera_poses", "ArmIK", "periodic_joint_trajectory", "rot_x", "rot_y", "rot_z"]

ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
CAMERA_FRAME = "camera_cv"  # site at the optical centre in OpenCV axes (ur5.xml)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# Nominal camera orientation: looking straight down (z_cv = -z_world), image right (x_cv)
# along +x_world (away from the arm base; objects lie with their long side along x, the
# image's wide side), image down (y_cv) along -y_world.
R_DOWN = np.diag([1.0, -1.0, -1.0])


def camera_poses(t_s, pivot_m, height_m: float, tilt_deg: float, yaw_deg: float, period_s: float,
                 azimuth_deg: float = 0.0) -> np.ndarray:
    """World-from-camera poses of the periodic motion.

    t_s: (T,) seconds.  pivot_m: (3,) world point kept at the image centre.
    height_m: camera-to-pivot distance.  tilt_deg: cone half-angle of the optical axis
    around the vertical; yaw_deg: amplitude of the roll about the optical axis;
    period_s: motion period; azimuth_deg: fixed rotation of the whole pattern about
    the vertical.  Returns (T, 4, 4), OpenCV camera axes.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    phase = 2.0 * np.pi * t / period_s
    tilt, yaw, az = np.radians(tilt_deg), np.radians(yaw_deg), np.radians(azimuth_deg)
    out = np.zeros((t.size, 4, 4))
    out[:, 3, 3] = 1.0
    pivot = np.asarray(pivot_m, dtype=np.float64)
    for i, ph in enumerate(phase):
        # Tilt: rotate the down-looking camera by `tilt` about a horizontal axis that turns
        # with the phase; roll: about the camera's own optical axis.
        axis = np.array([np.cos(ph), np.sin(ph), 0.0])
        R_tilt = _axis_angle(axis, tilt)
        R = rot_z(az) @ R_tilt @ R_DOWN @ rot_z(yaw * np.sin(ph))
        out[i, :3, :3] = R
        out[i, :3, 3] = pivot - height_m * R[:, 2]
    return out


def _axis_angle(axis, angle):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class ArmIK:
    """Damped-least-squares IK of the camera frame on pinocchio's model of ``ur5.xml``.

    base_pose: (4, 4) world-from-arm-base (where the scene mounts the arm; pinocchio's
    MJCF parser places the root body at its own origin, so the mount is applied here).
    """

    def __init__(self, mjcf_path: str, base_pose: np.ndarray):
        import pinocchio as pin

        self.pin = pin
        self.model = pin.buildModelFromMJCF(str(mjcf_path))
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(CAMERA_FRAME)
        self.q_idx = np.array([self.model.idx_qs[self.model.getJointId(j)] for j in ARM_JOINTS])
        self.base_pose = np.asarray(base_pose, dtype=np.float64)
        self.base_inv = np.linalg.inv(self.base_pose)
        self.lower = self.model.lowerPositionLimit[self.q_idx]
        self.upper = self.model.upperPositionLimit[self.q_idx]

    def full_q(self, q_arm):
        q = np.zeros(self.model.nq)  # fingers at 0 = fully open
        q[self.q_idx] = q_arm
        return q

    def camera_pose(self, q_arm) -> np.ndarray:
        """(6,) joint angles -> (4, 4) world-from-camera, OpenCV axes."""
        self.pin.framesForwardKinematics(self.model, self.data, self.full_q(q_arm))
        return self.base_pose @ self.data.oMf[self.frame_id].homogeneous

    def solve(self, world_from_cam: np.ndarray, q0, iters: int = 200, tol: float = 1e-10,
              damping: float = 1e-4, max_step_rad: float = 0.2):
        """-> (q (6,), residual): residual = |log6(current^-1 desired)| (m and rad mixed)."""
        pin = self.pin
        target = pin.SE3(self.base_inv @ np.asarray(world_from_cam))
        q = np.array(q0, dtype=np.float64)
        err = np.inf
        for _ in range(iters):
            qf = self.full_q(q)
            pin.framesForwardKinematics(self.model, self.data, qf)
            iMd = self.data.oMf[self.frame_id].actInv(target)
            e = pin.log6(iMd).vector
            err = float(np.linalg.norm(e))
            if err < tol:
                break
            J = pin.computeFrameJacobian(self.model, self.data, qf, self.frame_id, pin.LOCAL)[:, self.q_idx]
            J = pin.Jlog6(iMd.inverse()) @ J
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
            step = np.abs(dq).max()
            q = q + (dq if step <= max_step_rad else dq * (max_step_rad / step))
        return q, err


def periodic_joint_trajectory(ik: ArmIK, poses: np.ndarray, period_s: float, q_init, tol: float = 1e-7):
    """IK over one period of poses sampled at k * period / N -> periodic cubic spline.

    poses: (N, 4, 4) at t = k * period_s / N, k = 0..N-1.  q_init: (6,) seed near the first.
    Returns (spline of q(t) with period period_s, worst residual).  Raises ValueError when
    a pose cannot be reached.
    """
    n = len(poses)
    qs = np.zeros((n + 1, 6))
    q = np.asarray(q_init, dtype=np.float64)
    worst = 0.0
    for k in range(n + 1):  # k = n closes the loop (same pose as k = 0)
        q, err = ik.solve(poses[k % n], q)
        worst = max(worst, err)
        if err > tol or np.any(q < ik.lower) or np.any(q > ik.upper):
            raise ValueError(
                f"camera trajectory out of the arm's reach (IK residual {err:.2g} at t = {k * period_s / n:.3f} s): "
                "lower camera_height_m / tilt_deg / yaw_deg or move the object closer to the arm")
        qs[k] = q
    if np.abs(qs[n] - qs[0]).max() > 1e-6:
        raise ValueError("IK did not return to its start after one period (multiple IK branches): "
                         "reduce tilt_deg / yaw_deg")
    qs[n] = qs[0]
    t = np.arange(n + 1) * (period_s / n)
    return CubicSpline(t, qs, bc_type="periodic"), worst
