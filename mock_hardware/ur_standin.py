"""A stand-in for the ur_rtde interfaces the UR driver calls, backed by the cell.

The TCP is the simulated rubber tip; poses are in the robot base frame,
placed at ``T_world_base`` beside the table; measured forces are MuJoCo's
contact forces on the tip (low-pass filtered like the UR's wrench). Each
control period (``speedL``) advances the physics by one step instead of
waiting for wall time. Faults can be injected: a protective stop or a
force spike after N slide periods, and a lost connection after N calls
(the RTDE watchdog then stops the script as the real one does).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.kinematics import URKinematics
from drivers.types import DEFAULT_PRESS_FORCE_N
from drivers.ur_arm import DOWN_RV, URConfig, Workspace, pose_to_matrix
from mock_hardware.cell import SimCell

# A UR10e (1.3 m reach) stands at the far edge of the table, outside the
# camera view, and reaches all of it.
T_WORLD_BASE = np.array([[1.0, 0, 0, 0.0], [0, 1.0, 0, 0.62], [0, 0, 1.0, 0.0], [0, 0, 0, 1.0]])


# Where the arm waits: beside the table, outside the camera's view (x > 0.65 m).
CLEAR_POSE = (0.75, -0.5, 0.30, *DOWN_RV)


@dataclass
class FaultPlan:
    protective_stop_after_periods: int | None = None
    force_spike_after_periods: int | None = None
    force_spike_n: float = 60.0
    lose_connection_after_calls: int | None = None
    interrupt_after_periods: int | None = None  # KeyboardInterrupt from inside the slide, as Ctrl-C would
    # Faults armed when the N-th pull (1-based) presses down: fault name -> N (see FAULTS).
    at_pull: dict[str, int] = field(default_factory=dict)


# What `run-trial --arm ur-sim --inject NAME@N` can do during the N-th pull, and when within it.
FAULTS = {
    "protective-stop": "the robot goes into a protective stop 20 control periods into the slide",
    "force-spike": f"the wrist reads a 60 N spike 10 periods into the slide (over the hard limit)",
    "disconnect": "the RTDE connection drops 30 calls into the slide (the watchdog stops the script)",
    "interrupt": "Ctrl-C (KeyboardInterrupt) 15 periods into the slide",
}


def parse_faults(specs: list[str]) -> FaultPlan:
    """``["protective-stop@3", ...]`` -> a FaultPlan; a bad name or step is refused with the choices."""
    from drivers.errors import ConfigError

    plan = FaultPlan()
    for spec in specs:
        name, _, step = spec.partition("@")
        if name not in FAULTS or not step.isdigit() or int(step) < 1:
            raise ConfigError(f"--inject {spec!r}: give NAME@PULL with PULL >= 1 and NAME one of "
                              + "; ".join(f"{k} ({v})" for k, v in FAULTS.items()))
        if name in plan.at_pull:
            raise ConfigError(f"--inject names {name} twice; one pull per fault")
        plan.at_pull[name] = int(step)
    return plan


def standin_config(**overrides) -> URConfig:
    """URConfig matching the simulated cell: workspace = the table in view, in the base frame."""
    lo = (-0.6, -0.62 - 0.45, -0.01)
    hi = (0.6, -0.62 + 0.45, 0.45)
    base = dict(ip="sim", model="ur10e", workspace=Workspace(lo, hi), clear_pose=CLEAR_POSE,
                press_force_n=DEFAULT_PRESS_FORCE_N, hard_force_limit_n=15.0, contact_speed_m_s=0.1, slide_speed_m_s=0.3)
    base.update(overrides)
    return URConfig(**base)


def _at_standin_step(method: Callable[..., bool]) -> Callable[..., bool]:
    """Run a motion command with the cell at the stand-in's timestep, and back after."""

    @functools.wraps(method)
    def at_step(self: SimRTDE, *args: Any, **kwargs: Any) -> bool:
        with self.cell.timestep(self.timestep_s):
            return method(self, *args, **kwargs)

    return at_step


class SimRTDE:
    """Both RTDEControlInterface and RTDEReceiveInterface, in one object."""

    CONTACT_FORCE_N = 1.0

    def __init__(self, cell: SimCell, faults: FaultPlan | None = None, T_world_base: np.ndarray = T_WORLD_BASE, model: str = "ur10e") -> None:
        self.cell = cell
        # Streamed commands cannot be run again at a finer step when a pull
        # ends unphysically (mock_hardware/refine.py), so the stand-in moves
        # the cell at the first fine step throughout.
        self.timestep_s = min(cell.dt, *cell.physics.fine_timesteps_s[:1])
        self.faults = faults or FaultPlan()
        self.T_world_base = T_world_base
        self.T_base_world = np.linalg.inv(T_world_base)
        self.kinematics = URKinematics(model)
        self.connected = True
        self.program_running = True
        self.protective_stop = False
        self.emergency_stop = False
        self.force_mode_active = False
        self.teach_mode = False
        self.tcp_offset = [0.0] * 6
        self.watchdog_hz = 0.0
        self.calls = 0
        self.pulls = 0
        self.slide_periods = 0
        self.spike_steps = 0
        self._filtered = np.zeros(3)
        self._force_offset = np.zeros(3)
        # The arm starts at its clear pose.
        clear_tcp = np.array([*CLEAR_POSE[:2], CLEAR_POSE[2] + cell.physics.tip_radius_m, 1.0])
        clear_world = (T_world_base @ clear_tcp)[:3]
        cell.teleport_tip(clear_world)
        self._setpoint_world = cell.tip_xyz.copy()
        self._q = URKinematics.HOME_Q.copy()
        self.log: list[str] = []

    # --- plumbing ----------------------------------------------------------------------
    def _arm_faults(self) -> None:
        """The faults planned for this pull, counted from now."""
        plan = self.faults.at_pull
        if plan.get("protective-stop") == self.pulls:
            self.faults.protective_stop_after_periods = self.slide_periods + 20
        if plan.get("force-spike") == self.pulls:
            self.faults.force_spike_after_periods = self.slide_periods + 10
        if plan.get("disconnect") == self.pulls:
            self.faults.lose_connection_after_calls = self.calls + 30
        if plan.get("interrupt") == self.pulls:
            self.faults.interrupt_after_periods = self.slide_periods + 15

    def _call(self, name: str) -> None:
        self.calls += 1
        lose = self.faults.lose_connection_after_calls
        if lose is not None and self.calls > lose and self.connected:
            self.connected = False
            self._watchdog_expired()
        if not self.connected:
            raise RuntimeError(f"RTDE connection lost ({name})")
        self.log.append(name)

    def _watchdog_expired(self) -> None:
        # ur_rtde's script stops the robot when no kick arrives in time: force
        # mode ends and the arm holds where it is.
        self._stop_pressing()

    def _stop_pressing(self) -> None:
        if self.force_mode_active:
            self.force_mode_active = False
        self.cell.position_mode()
        self._setpoint_world = self.cell.tip_xyz.copy()
        # Hold at the height where the press force is released.
        self._setpoint_world[2] = max(self._setpoint_world[2], self.cell.surface_height_m(self._setpoint_world[:2]) + self.cell.physics.tip_radius_m)
        self.cell.set_tip_target(self._setpoint_world)

    def _step(self) -> None:
        self.cell.set_tip_target(self._setpoint_world)
        self.cell.step()
        dt = self.cell.dt
        alpha = min(1.0, dt / 0.03)
        self._filtered += alpha * (self.cell.tip_contact_force() - self._filtered)
        if self.spike_steps > 0:
            self.spike_steps -= 1

    def _tcp_world(self) -> np.ndarray:
        return self.cell.tcp_xyz

    def _world_from_pose(self, pose) -> np.ndarray:
        return (self.T_world_base @ np.append(np.asarray(pose[:3], dtype=float), 1.0))[:3]

    def _move_to(self, target_tip_world: np.ndarray, speed: float) -> None:
        start = self._setpoint_world.copy()
        clear = float(self.cell.vertices[:, 2].max()) + self.cell.physics.tip_radius_m + 0.015
        if min(start[2], target_tip_world[2]) > clear and not self.force_mode_active:
            # Free-space motion above everything: jump the tip there, but let
            # the cloth have the time the motion takes to settle (up to 1 s).
            duration = float(np.linalg.norm(target_tip_world - start)) / max(speed, 1e-6)
            self.cell.teleport_tip(target_tip_world)
            self._setpoint_world = target_tip_world.copy()
            self.cell.settle(max_time_s=min(duration, 1.0), speed_tol_m_s=0.02, min_time_s=self.cell.dt)
            return
        n = max(1, int(np.linalg.norm(target_tip_world - start) / max(speed, 1e-6) / self.cell.dt))
        for k in range(1, n + 1):
            if self.protective_stop or self.emergency_stop:
                return
            self._setpoint_world = start + (target_tip_world - start) * k / n
            self._step()
        for _ in range(int(0.05 / self.cell.dt)):  # settle on the target
            self._step()

    # --- receive interface ---------------------------------------------------------------
    def isConnected(self) -> bool:
        return self.connected

    def getActualTCPPose(self) -> list[float]:
        self._call("getActualTCPPose")
        p = (self.T_base_world @ np.append(self._tcp_world(), 1.0))[:3]
        return [float(p[0]), float(p[1]), float(p[2]), *DOWN_RV]

    def getActualTCPForce(self) -> list[float]:
        """External force on the tool in the base frame, plus a zero torque."""
        self._call("getActualTCPForce")
        f = self.T_base_world[:3, :3] @ (self._filtered - self._force_offset)
        if self.spike_steps > 0:
            f = f + np.array([0.0, 0.0, self.faults.force_spike_n])
        return [float(f[0]), float(f[1]), float(f[2]), 0.0, 0.0, 0.0]

    def getActualQ(self) -> list[float]:
        self._call("getActualQ")
        T = pose_to_matrix(self.getActualTCPPose())
        result = self.kinematics.ik(T, self._q)
        self._q = result.q
        return [float(v) for v in result.q]

    def isProtectiveStopped(self) -> bool:
        self._call("isProtectiveStopped")
        return self.protective_stop

    def isEmergencyStopped(self) -> bool:
        self._call("isEmergencyStopped")
        return self.emergency_stop

    def getSafetyMode(self) -> int:
        self._call("getSafetyMode")
        return 7 if self.emergency_stop else 3 if self.protective_stop else 1

    def getRobotMode(self) -> int:
        self._call("getRobotMode")
        return 7  # running

    # --- control interface ---------------------------------------------------------------
    def isProgramRunning(self) -> bool:
        self._call("isProgramRunning")
        return self.program_running

    def setTcp(self, offset: list[float]) -> bool:
        self._call("setTcp")
        self.tcp_offset = list(offset)
        self.kinematics = URKinematics(self.kinematics.name, pose_to_matrix(self.tcp_offset))
        return True

    def setWatchdog(self, hz: float) -> bool:
        self._call("setWatchdog")
        self.watchdog_hz = hz
        return True

    def kickWatchdog(self) -> bool:
        self._call("kickWatchdog")
        return True

    def zeroFtSensor(self) -> bool:
        self._call("zeroFtSensor")
        self._force_offset = self._filtered.copy()
        return True

    @_at_standin_step
    def moveL(self, pose: list[float], speed: float = 0.25, acceleration: float = 1.2) -> bool:
        self._call("moveL")
        if self.protective_stop or self.emergency_stop:
            return False
        tcp_world = self._world_from_pose(pose)
        self._move_to(tcp_world + np.array([0.0, 0.0, self.cell.physics.tip_radius_m]), speed)
        return True

    def teachMode(self) -> bool:
        self._call("teachMode")
        self.teach_mode = True
        return True

    def endTeachMode(self) -> bool:
        self._call("endTeachMode")
        self.teach_mode = False
        return True

    @_at_standin_step
    def moveUntilContact(self, xd: list[float], direction: list[float] | None = None, acceleration: float = 1.2) -> bool:
        self._call("moveUntilContact")
        self.pulls += 1
        self._arm_faults()
        v = self.T_world_base[:3, :3] @ np.asarray(xd[:3], dtype=float)
        floor = self.cell.physics.tip_radius_m - 0.01
        t = 0.0
        while self._setpoint_world[2] > floor or t < 0.5:
            if self.protective_stop:
                return False
            self._setpoint_world = self._setpoint_world + v * self.cell.dt
            self._setpoint_world[2] = max(self._setpoint_world[2], floor)
            self._step()
            t += self.cell.dt
            if self._filtered[2] - self._force_offset[2] >= self.CONTACT_FORCE_N:
                # Like the UR: stop at the point of contact.
                self._setpoint_world = self.cell.tip_xyz.copy()
                return True
            if t > 3.0:
                break
        return False

    def forceMode(self, task_frame, selection, wrench, ftype, limits) -> bool:
        self._call("forceMode")
        if self.protective_stop or self.emergency_stop:
            return False
        if not self.force_mode_active:
            self.force_mode_active = True
        # Base and world z coincide here, so a z wrench is a world z force.
        self.cell.force_mode(-float(wrench[2]), damping_n_s_m=5.0)
        return True

    def forceModeStop(self) -> bool:
        self._call("forceModeStop")
        self._stop_pressing()
        return True

    def initPeriod(self) -> float:
        self._call("initPeriod")
        return 0.0

    def waitPeriod(self, t_start: float) -> None:
        self._call("waitPeriod")

    @_at_standin_step
    def speedL(self, xd: list[float], acceleration: float = 0.25, time: float = 0.0) -> bool:
        self._call("speedL")
        if self.protective_stop or self.emergency_stop:
            return False
        self.slide_periods += 1
        if self.faults.interrupt_after_periods is not None and self.slide_periods == self.faults.interrupt_after_periods:
            raise KeyboardInterrupt  # what Ctrl-C raises in the driver's control loop
        if self.faults.protective_stop_after_periods is not None and self.slide_periods > self.faults.protective_stop_after_periods:
            self.protective_stop = True
            self._stop_pressing()
            return False
        if self.faults.force_spike_after_periods is not None and self.slide_periods == self.faults.force_spike_after_periods:
            self.spike_steps = 3
        v = self.T_world_base[:3, :3] @ np.asarray(xd[:3], dtype=float)
        self._setpoint_world[:2] = self._setpoint_world[:2] + v[:2] * self.cell.dt
        self._step()
        return True

    def speedStop(self, acceleration: float = 10.0) -> bool:
        self._call("speedStop")
        return True

    def stopScript(self) -> None:
        self._call("stopScript")
        self.program_running = False

    def disconnect(self) -> None:
        self.connected = False

    def triggerProtectiveStop(self) -> bool:
        self._call("triggerProtectiveStop")
        self.protective_stop = True
        self._stop_pressing()
        return True


def standin_clock(standin: SimRTDE):
    """The stand-in robot's clock: the simulation's time, which its control periods advance."""
    return lambda: float(standin.cell.data.time)


def standin_interfaces(standin: SimRTDE):
    """An ``interfaces`` factory for URArm that hands out the stand-in."""

    def make(ip: str):
        return standin, standin

    return make
