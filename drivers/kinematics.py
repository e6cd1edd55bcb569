"""UR e-series kinematics from Universal Robots' published DH parameters.

The model is a URDF generated from the DH table (joint i sits at
Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) after joint i-1), loaded into
pinocchio for forward kinematics and into placo for inverse kinematics.
``tool0`` is the flange; the TCP (the rubber tip) is offset from it by the
configured ``T_flange_tcp``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from drivers.errors import ConfigError, SafetyError

# d1, a2, a3, d4, d5, d6 in metres (Universal Robots, "DH parameters for calculations of kinematics").
UR_DH = {
    "ur3e": (0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
    "ur5e": (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
    "ur10e": (0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
    "ur16e": (0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
}
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
# Every e-series joint turns +-360 degrees; the elbow is kept to +-180 so the
# arm cannot fold through itself.
JOINT_LIMITS = ((-2 * np.pi, 2 * np.pi),) * 2 + ((-np.pi, np.pi),) + ((-2 * np.pi, 2 * np.pi),) * 3


def dh_table(model: str) -> list[tuple[float, float, float]]:
    """(d, a, alpha) per joint."""
    if model not in UR_DH:
        raise ConfigError(f"unknown robot model {model!r}; choose one of {', '.join(UR_DH)}")
    d1, a2, a3, d4, d5, d6 = UR_DH[model]
    d = (d1, 0.0, 0.0, d4, d5, d6)
    a = (0.0, a2, a3, 0.0, 0.0, 0.0)
    return list(zip(d, a, ALPHA))


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    if abs(np.cos(pitch)) > 1e-9:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll, yaw = 0.0, np.arctan2(-R[0, 1], R[1, 1])
    return float(roll), float(pitch), float(yaw)


def urdf_from_dh(model: str) -> str:
    links = ["base_link"] + [f"link{i}" for i in range(1, 7)] + ["tool0"]
    parts = [f'<robot name="{model}">']
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    for link in links:
        parts.append(f'<link name="{link}">{inertial}</link>')
    placement = np.eye(4)  # of joint i in link i-1
    for i, (d, a, alpha) in enumerate(dh_table(model)):
        xyz = placement[:3, 3]
        rpy = _rpy(placement[:3, :3])
        lo, hi = JOINT_LIMITS[i]
        parts.append(
            f'<joint name="joint{i + 1}" type="revolute"><parent link="{links[i]}"/><child link="{links[i + 1]}"/>'
            f'<origin xyz="{xyz[0]:.9f} {xyz[1]:.9f} {xyz[2]:.9f}" rpy="{rpy[0]:.9f} {rpy[1]:.9f} {rpy[2]:.9f}"/>'
            f'<axis xyz="0 0 1"/><limit lower="{lo}" upper="{hi}" effort="150" velocity="3.14"/></joint>'
        )
        placement = dh_transform(0.0, d, a, alpha)
    xyz, rpy = placement[:3, 3], _rpy(placement[:3, :3])
    parts.append(
        f'<joint name="flange" type="fixed"><parent link="link6"/><child link="tool0"/>'
        f'<origin xyz="{xyz[0]:.9f} {xyz[1]:.9f} {xyz[2]:.9f}" rpy="{rpy[0]:.9f} {rpy[1]:.9f} {rpy[2]:.9f}"/></joint>'
    )
    parts.append("</robot>")
    return "\n".join(parts)


@lru_cache(maxsize=8)
def _urdf_file(model: str) -> str:
    folder = Path(tempfile.mkdtemp(prefix=f"robot_app_{model}_"))
    path = folder / f"{model}.urdf"
    path.write_text(urdf_from_dh(model))
    return str(path)


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int

    def reached(self, tol_m: float = 1e-4, tol_rad: float = 0.01) -> bool:
        return self.position_error_m <= tol_m and self.rotation_error_rad <= tol_rad


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    R = T_a[:3, :3].T @ T_b[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    return dp, angle


class URKinematics:
    """FK (pinocchio) and IK (placo) of one UR model with a TCP offset."""

    # A comfortable elbow-up configuration with the tool pointing down.
    HOME_Q = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

    def __init__(self, model: str = "ur5e", T_flange_tcp: np.ndarray | None = None) -> None:
        import pinocchio as pin

        self.name = model
        self.urdf_path = _urdf_file(model)
        self.model = pin.buildModelFromUrdf(self.urdf_path)
        self.data = self.model.createData()
        self.tool_frame = self.model.getFrameId("tool0")
        self.T_flange_tcp = np.eye(4) if T_flange_tcp is None else np.asarray(T_flange_tcp, dtype=float)
        self.lower = np.array([lo for lo, _ in JOINT_LIMITS])
        self.upper = np.array([hi for _, hi in JOINT_LIMITS])
        self._placo_robot = None

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.tool_frame].homogeneous.copy()

    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_base_tcp."""
        return self.flange_pose(q) @ self.T_flange_tcp

    def seeds(self, T_base_tcp: np.ndarray) -> list[np.ndarray]:
        """Starting configurations aimed at the target: the arm at q1 = 0
        reaches along -x, so the base turns to atan2(-y, -x)."""
        x, y = T_base_tcp[0, 3], T_base_tcp[1, 3]
        aim = float(np.arctan2(-y, -x))
        return [
            np.array([aim, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
            np.array([aim, -np.pi / 3, np.pi / 3, -np.pi / 2, -np.pi / 2, 0.0]),
            np.array([aim, -2 * np.pi / 3, 2 * np.pi / 3, -np.pi / 2, -np.pi / 2, 0.0]),
            # Elbow folded: low targets close to the base.
            np.array([aim, -2.0, 2.5, -2.0, -np.pi / 2, 0.0]),
        ]

    def ik(self, T_base_tcp: np.ndarray, q_seed: np.ndarray | None = None, iterations: int = 200) -> IKResult:
        """Joint angles reaching the TCP pose within the joint limits (placo).

        Tries ``q_seed`` first, then seeds aimed at the target; returns the
        first solution that reaches, else the closest attempt.
        """
        best: IKResult | None = None
        for seed in ([np.asarray(q_seed, dtype=float)] if q_seed is not None else []) + self.seeds(T_base_tcp):
            result = self._ik_from(T_base_tcp, seed, iterations)
            if result.reached():
                return result
            if best is None or result.position_error_m < best.position_error_m:
                best = result
        assert best is not None
        return best

    def _ik_from(self, T_base_tcp: np.ndarray, q0: np.ndarray, iterations: int) -> IKResult:
        import placo

        if self._placo_robot is None:
            self._placo_robot = placo.RobotWrapper(self.urdf_path, placo.Flags.ignore_collisions)
        robot = self._placo_robot
        target_flange = np.asarray(T_base_tcp, dtype=float) @ np.linalg.inv(self.T_flange_tcp)
        for i, value in enumerate(q0):
            robot.set_joint(f"joint{i + 1}", float(value))
        robot.update_kinematics()
        solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(True)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(False)
        task = solver.add_frame_task("tool0", target_flange)
        task.configure("tool0", "soft", 1.0, 1.0)
        solver.add_regularization_task(1e-6)
        q = q0.copy()
        n = 0
        for n in range(1, iterations + 1):
            solver.solve(True)
            robot.update_kinematics()
            q = np.array([robot.get_joint(f"joint{i + 1}") for i in range(6)])
            dp, dr = pose_error(self.flange_pose(q), target_flange)
            if dp < 2e-5 and dr < 2e-4:
                break
        dp, dr = pose_error(self.flange_pose(q), target_flange)
        return IKResult(q, dp, dr, n)

    def check_reachable(self, poses: dict[str, np.ndarray], q_seed: np.ndarray | None = None) -> list[np.ndarray]:
        """IK for each named pose in turn (each seeded by the last); SafetyError if any fails."""
        q = q_seed
        solutions = []
        for name, T in poses.items():
            result = self.ik(T, q)
            if not result.reached():
                raise SafetyError(
                    f"the {name} pose at ({T[0, 3]:.3f}, {T[1, 3]:.3f}, {T[2, 3]:.3f}) m is out of reach of the "
                    f"{self.name} (off by {result.position_error_m * 1000:.1f} mm); choose another action"
                )
            q = result.q
            solutions.append(q)
        return solutions
