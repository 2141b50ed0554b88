"""Joint-space PD and Cartesian impedance control of the simulated arm, run at the physics rate.

Both laws add MuJoCo's bias forces (gravity, Coriolis) so gains mean what they say: the
impedance stiffness is in N/m and N m/rad at the tcp, so pressing a surface with the target
`d` metres below it gives `K d` newtons at steady state. Torques are clipped to the published
effort limits and a soft barrier keeps the joints off their limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from v2f.errors import ConfigError
from v2f.geometry import Pose, rotation_error


@dataclass(frozen=True)
class ImpedanceGains:
    translational_stiffness: tuple[float, float, float] = (2000.0, 2000.0, 2000.0)  # N/m, base axes
    rotational_stiffness: tuple[float, float, float] = (80.0, 80.0, 80.0)  # N m/rad
    damping_ratio: float = 1.0  # of the task-space mass-spring, per axis
    nullspace_stiffness: float = 4.0  # N m/rad towards the rest posture
    max_position_error_m: float = 0.05  # clamp of the spring stretch: bounds force on big jumps
    max_rotation_error_rad: float = 0.5

    def __post_init__(self) -> None:
        values = (*self.translational_stiffness, *self.rotational_stiffness, self.damping_ratio)
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise ConfigError(f"impedance gains must be finite and >= 0, got {self}")


@dataclass(frozen=True)
class JointGains:
    stiffness: tuple[float, ...] = (600.0, 600.0, 400.0, 150.0, 120.0, 60.0)  # N m/rad
    damping: tuple[float, ...] = (50.0, 50.0, 35.0, 12.0, 10.0, 5.0)  # N m s/rad


class ArmController:
    """Computes arm joint torques from the latest target; one instance per simulated robot."""

    LIMIT_MARGIN_RAD = 0.08
    LIMIT_STIFFNESS = 60.0  # N m/rad inside the margin

    def __init__(
        self, model: mujoco.MjModel, arm_dofs: np.ndarray, tcp_site: int, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        self.model = model
        self.dofs = arm_dofs
        self.qpos_index = np.array([model.jnt_qposadr[model.dof_jntid[i]] for i in arm_dofs])
        self.tcp_site = tcp_site
        self.lower, self.upper = lower, upper
        self.effort = model.actuator_ctrlrange[: len(arm_dofs), 1].copy()
        self.impedance = ImpedanceGains()
        self.joint_gains = JointGains()
        self.mode = "joint"
        self.joint_target = np.zeros(len(arm_dofs))
        self.pose_target: Pose | None = None
        self.rest_posture = np.zeros(len(arm_dofs))
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._task_damping = np.zeros((6, 6))
        self._nullspace = np.eye(len(arm_dofs))

    def hold(self, q: np.ndarray) -> None:
        self.mode, self.joint_target = "joint", q.copy()

    def track_pose(self, target: Pose) -> None:
        self.mode, self.pose_target = "pose", target

    def refresh(self, data: mujoco.MjData) -> None:
        """Once per control step: task-space inertia -> damping matrix and nullspace projector.

        These change slowly with the configuration, so computing them at 30 Hz instead of at the
        physics rate saves most of the controller's cost without changing its behaviour.
        """
        if self.mode != "pose":
            return
        jac = self._jacobian(data)
        full = np.zeros((6, self.model.nv))
        full[:, self.dofs] = jac
        solved = np.zeros((6, self.model.nv))
        mujoco.mj_solveM(self.model, data, solved, full)  # rows of (M^-1 J^T)^T
        minv_jt_arm = solved.T[self.dofs]
        lam = np.linalg.inv(jac @ minv_jt_arm + 1e-6 * np.eye(6))
        stiffness = np.array([*self.impedance.translational_stiffness, *self.impedance.rotational_stiffness])
        # Critical damping of M x'' + D x' + K x with M the (symmetric square root) task inertia.
        evals, evecs = np.linalg.eigh(lam)
        lam_sqrt = evecs @ np.diag(np.sqrt(np.clip(evals, 0, None))) @ evecs.T
        k_sqrt = np.diag(np.sqrt(stiffness))
        self._task_damping = self.impedance.damping_ratio * (lam_sqrt @ k_sqrt + k_sqrt @ lam_sqrt)
        dyn_pinv = minv_jt_arm @ lam  # dynamically consistent generalised inverse
        self._nullspace = np.eye(len(self.dofs)) - jac.T @ dyn_pinv.T

    def torques(self, data: mujoco.MjData) -> np.ndarray:
        q = data.qpos[self.qpos_index]
        qd = data.qvel[self.dofs]
        bias = data.qfrc_bias[self.dofs]
        if self.mode == "joint":
            gains = self.joint_gains
            tau = np.multiply(gains.stiffness, self.joint_target - q) - np.multiply(gains.damping, qd) + bias
        else:
            tau = self._impedance(data, q, qd) + bias
        tau += self._limit_barrier(q)
        return np.clip(tau, -self.effort, self.effort)

    def _impedance(self, data: mujoco.MjData, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        assert self.pose_target is not None
        g = self.impedance
        jac = self._jacobian(data)
        position = data.site_xpos[self.tcp_site]
        rotation = data.site_xmat[self.tcp_site].reshape(3, 3)
        err_p = self.pose_target.position - position
        err_r = rotation_error(self.pose_target.rotation, rotation)
        err_p *= min(1.0, g.max_position_error_m / max(np.linalg.norm(err_p), 1e-12))
        err_r *= min(1.0, g.max_rotation_error_rad / max(np.linalg.norm(err_r), 1e-12))
        stiffness = np.array([*g.translational_stiffness, *g.rotational_stiffness])
        wrench = stiffness * np.concatenate([err_p, err_r]) - self._task_damping @ (jac @ qd)
        posture = g.nullspace_stiffness * (self.rest_posture - q) - 2 * np.sqrt(g.nullspace_stiffness) * qd
        return jac.T @ wrench + self._nullspace @ posture

    def _jacobian(self, data: mujoco.MjData) -> np.ndarray:
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.tcp_site)
        return np.vstack([self._jacp[:, self.dofs], self._jacr[:, self.dofs]])

    def _limit_barrier(self, q: np.ndarray) -> np.ndarray:
        below = np.clip(self.lower + self.LIMIT_MARGIN_RAD - q, 0.0, None)
        above = np.clip(q - (self.upper - self.LIMIT_MARGIN_RAD), 0.0, None)
        return self.LIMIT_STIFFNESS * (below - above)
