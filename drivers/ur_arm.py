"""Universal Robots e-series arm over RTDE (ur_rtde), with force-limited pulls.

The pull: moveL above the start at a safe height -> moveUntilContact down
-> force mode on z (press with a set force) while speedL slides in x, y
by d -> force mode off -> lift -> clear pose. Every value comes from
``URConfig``; every failure path ends with force mode stopped, the tip
lifted where the robot still moves, and an ArmError that says what
happened.

Testing seam: ``interfaces`` builds the (control, receive) pair; by
default it opens ``rtde_control.RTDEControlInterface`` and
``rtde_receive.RTDEReceiveInterface`` (imported only here, only then).
The simulated stand-in in ``mock_hardware.ur_standin`` has the same
methods, its TCP moving in the MuJoCo cell.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.protocols import ConnectedInWith
from drivers.errors import ArmError, ConfigError, ForceLimitError, SafetyError
from drivers.kinematics import URKinematics
from drivers.types import PullCommand, PullResult
from drivers.workspace import Workspace, longest_slide_inside, shortened_note

# Tool pointing straight down (tool z = base -z): rotation vector (pi, 0, 0).
DOWN_RV = (np.pi, 0.0, 0.0)


@dataclass(frozen=True)
class URConfig:
    ip: str = "192.168.1.10"
    model: str = "ur5e"
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.12, 0.0, 0.0, 0.0)  # flange -> rubber tip, m / rotation vector
    table_z_m: float = 0.0  # table surface in the base frame
    # Above the table before descending and after lifting: clears a hard-crumpled
    # pile (up to ~8 cm) so that free moves never drag the garment.
    approach_height_m: float = 0.15
    move_speed_m_s: float = 0.25
    move_accel_m_s2: float = 0.5
    contact_speed_m_s: float = 0.03
    slide_speed_m_s: float = 0.1
    slide_accel_m_s2: float = 0.5
    press_force_n: float = 5.0  # a real rubber tip on a real table; the simulated cell uses DEFAULT_PRESS_FORCE_N
    hard_force_limit_n: float = 25.0
    max_press_travel_m: float = 0.03  # force mode may sink the tip at most this far
    period_s: float = 0.002  # 500 Hz control loop
    watchdog_hz: float = 10.0
    connect_retries: int = 3
    retry_delay_s: float = 1.0
    clear_pose: tuple[float, ...] = (0.0, -0.3, 0.35, np.pi, 0.0, 0.0)
    workspace: Workspace = field(default_factory=Workspace)
    # A slide that would leave the workspace is cut at its edge (minus a margin)
    # when at least min_slide_m remains: a garment near the edge of reach can
    # still be pulled outwards, by less. Off: such pulls are refused.
    shorten_to_workspace: bool = True
    min_slide_m: float = 0.03
    workspace_margin_m: float = 0.01
    # The slide may take at most this multiple of distance / speed (plus slide_time_margin_s).
    slide_time_factor: float = 2.0
    slide_time_margin_s: float = 1.0

    def __post_init__(self) -> None:
        positive = ("approach_height_m", "move_speed_m_s", "move_accel_m_s2", "contact_speed_m_s", "slide_speed_m_s",
                    "slide_accel_m_s2", "press_force_n", "hard_force_limit_n", "max_press_travel_m", "period_s",
                    "watchdog_hz", "slide_time_factor")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise ConfigError(f"arm {name} = {value!r} must be a positive number")
        check_press_force(self.press_force_n, self.hard_force_limit_n, "arm press_force_n")
        if self.slide_speed_m_s > 0.5 or self.move_speed_m_s > 1.0:
            raise ConfigError(f"arm speeds {self.slide_speed_m_s} / {self.move_speed_m_s} m/s are beyond a pull's "
                              "(slide at most 0.5 m/s, moves at most 1.0 m/s)")
        for name in ("tcp_offset", "clear_pose"):
            value = getattr(self, name)
            if len(value) != 6 or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in value):
                raise ConfigError(f"arm {name} = {value!r} must be six finite numbers (x, y, z m, rotation vector)")


def check_press_force(force_n: float, hard_limit_n: float, what: str = "press force") -> None:
    """A press force must push down, and stay under the arm's hard limit."""
    if isinstance(force_n, bool) or not isinstance(force_n, (int, float)) or not np.isfinite(force_n) \
            or not 0.0 < force_n <= hard_limit_n:
        raise SafetyError(f"{what} {force_n!r} N is outside (0, {hard_limit_n:g}] N: it must press down, at most "
                          f"the arm's hard limit (hard_force_limit_n)")


def _default_interfaces(ip: str) -> tuple[Any, Any]:
    import rtde_control
    import rtde_receive

    return rtde_control.RTDEControlInterface(ip), rtde_receive.RTDEReceiveInterface(ip)


def _rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rv, dtype=float).reshape(3, 1))
    return R


def pose_to_matrix(pose: list[float] | np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rotvec_to_matrix(np.asarray(pose[3:6]))
    T[:3, 3] = pose[:3]
    return T


SAFETY_MODES = {1: "normal", 2: "reduced", 3: "protective stop", 4: "recovery", 5: "safeguard stop",
                6: "system emergency stop", 7: "robot emergency stop", 8: "violation", 9: "fault"}


class URArm(ConnectedInWith):
    def __init__(self, config: URConfig = URConfig(), interfaces: Callable[[str], tuple[Any, Any]] = _default_interfaces,
                 sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.perf_counter) -> None:
        self.config = config
        self.identity = f"{config.model}:{config.ip}"
        self._interfaces = interfaces
        self._sleep = sleep
        # The robot's time: the wall clock on a real arm; a simulated arm passes its own, which a busy
        # computer slows down, so that the slide's time bound means the same on both.
        self._clock = clock
        self.control: Any = None
        self.receive: Any = None
        self.kinematics = URKinematics(config.model, pose_to_matrix(config.tcp_offset))
        self.last_plan_note = ""
        self.safe_state: dict[str, bool] | None = None  # what the last abort reached

    # --- connection --------------------------------------------------------------
    def connect(self) -> None:
        last: Exception | None = None
        for attempt in range(1, self.config.connect_retries + 1):
            try:
                self.control, self.receive = self._interfaces(self.config.ip)
                break
            except RuntimeError as exc:  # ur_rtde raises RuntimeError when it cannot connect
                last = exc
                if attempt < self.config.connect_retries:
                    self._sleep(self.config.retry_delay_s)
        else:
            raise ArmError(
                f"could not reach the UR at {self.config.ip} after {self.config.connect_retries} tries ({last}); "
                "check the cable and IP, and that the robot is powered on and in Remote Control mode"
            )
        self._raise_if_stopped("connecting")
        if not self.control.isProgramRunning():
            raise ArmError(
                f"connected to {self.config.ip} but the RTDE control script is not running; "
                "switch the pendant to Remote Control and release any stop, then connect again"
            )
        self.control.setTcp(list(self.config.tcp_offset))
        self.control.setWatchdog(self.config.watchdog_hz)

    def disconnect(self) -> None:
        if self.control is not None:
            try:
                self.control.forceModeStop()
                self.control.stopScript()
            finally:
                self.control.disconnect()
                if self.receive is not None:
                    self.receive.disconnect()
                self.control = self.receive = None

    # --- state -----------------------------------------------------------------------
    def tcp_pose(self) -> np.ndarray:
        return pose_to_matrix(self.receive.getActualTCPPose())

    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.receive.getActualQ())

    def tcp_force(self) -> np.ndarray:
        return np.asarray(self.receive.getActualTCPForce())

    def stop_state(self) -> str | None:
        if self.receive.isEmergencyStopped():
            return "emergency stop"
        if self.receive.isProtectiveStopped():
            return "protective stop"
        mode = int(self.receive.getSafetyMode())
        if mode not in (1, 2):
            return SAFETY_MODES.get(mode, f"safety mode {mode}")
        return None

    def _raise_if_stopped(self, doing: str) -> None:
        state = self.stop_state()
        if state is not None:
            raise ArmError(f"the robot is in {state} ({doing}); clear it on the pendant, then retry")

    # --- motions ---------------------------------------------------------------------
    def _pose(self, xyz: np.ndarray) -> list[float]:
        return [float(xyz[0]), float(xyz[1]), float(xyz[2]), *DOWN_RV]

    def move_clear(self) -> None:
        """To the clear pose; first force mode off and, if the tip is low, straight up (never sideways while pressing)."""
        if self.control is None:
            return
        self.control.forceModeStop()
        tcp = np.asarray(self.receive.getActualTCPPose())
        safe_z = self.config.table_z_m + self.config.approach_height_m
        if tcp[2] < safe_z - 1e-3:
            self._checked(self.control.moveL, self._pose(np.array([tcp[0], tcp[1], safe_z])),
                          self.config.move_speed_m_s, self.config.move_accel_m_s2)
        self._checked(self.control.moveL, list(self.config.clear_pose), self.config.move_speed_m_s, self.config.move_accel_m_s2)

    # --- calibration motions ----------------------------------------------------------
    def reachable(self, T_base_tcp: np.ndarray) -> bool:
        """Inside the workspace box and within the arm's inverse kinematics."""
        T = np.asarray(T_base_tcp, dtype=float)
        return self.config.workspace.contains(T[:3, 3]) and self.kinematics.ik(T, self.joint_positions()).reached()

    def move_to(self, T_base_tcp: np.ndarray, speed_m_s: float = 0.05) -> None:
        """A slow linear move to a full TCP pose (calibration); refused outside the workspace or reach."""
        T = np.asarray(T_base_tcp, dtype=float)
        if not self.reachable(T):
            raise SafetyError(
                f"the pose at ({T[0, 3]:.3f}, {T[1, 3]:.3f}, {T[2, 3]:.3f}) m is outside the workspace or out of reach"
            )
        import cv2

        rv = cv2.Rodrigues(T[:3, :3])[0].ravel()
        pose = [*map(float, T[:3, 3]), *map(float, rv)]
        self._checked(self.control.moveL, pose, min(speed_m_s, self.config.move_speed_m_s), self.config.move_accel_m_s2)

    def freedrive(self, on: bool) -> None:
        """Hand-guiding (teach mode) on or off."""
        if on:
            self._checked(self.control.teachMode)
        else:
            self._checked(self.control.endTeachMode)

    def _checked(self, motion: Callable, *args: Any) -> Any:
        try:
            ok = motion(*args)
        except RuntimeError as exc:
            raise ArmError(f"lost the connection to the UR during a motion ({exc}); check the network, then reconnect") from None
        self.control.kickWatchdog()
        self._raise_if_stopped("moving")
        if ok is False:
            raise ArmError("the robot refused the motion; check the pendant's log")
        return ok

    def _slide_inside_workspace(self, start: np.ndarray, direction: np.ndarray, distance_m: float) -> float:
        """The longest slide along ``direction`` (up to ``distance_m``) that ends inside the workspace."""
        c = self.config
        lo = np.array(c.workspace.lo[:2]) + c.workspace_margin_m
        hi = np.array(c.workspace.hi[:2]) - c.workspace_margin_m
        return longest_slide_inside(start, direction, distance_m, lo, hi)

    def plan_pull(self, command: PullCommand) -> dict[str, np.ndarray]:
        """The pull's poses, checked against the workspace and the arm's reach.

        A slide cut short at the workspace's edge is reported in
        ``self.last_plan_note`` (and in the pull's result).
        """
        c = self.config
        start = np.asarray(command.start_base, dtype=float).copy()
        start[2] = c.table_z_m
        direction = np.asarray(command.direction_base, dtype=float)
        direction = direction / max(np.linalg.norm(direction[:2]), 1e-12)
        distance = command.distance_m
        self.last_plan_note = ""
        end = start + np.array([direction[0], direction[1], 0.0]) * distance
        if c.shorten_to_workspace and c.workspace.contains(start, margin=1e-6) and not c.workspace.contains(end, margin=1e-6):
            fitted = self._slide_inside_workspace(start, direction, distance)
            if fitted >= c.min_slide_m:
                self.last_plan_note = shortened_note(distance, fitted)
                end = start + np.array([direction[0], direction[1], 0.0]) * fitted
        above = np.array([0, 0, c.approach_height_m])
        points = {"approach": start + above, "press": start, "slide end": end, "lift": end + above}
        for name, p in points.items():
            if not c.workspace.contains(p, margin=1e-6):
                raise SafetyError(
                    f"the {name} point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m is outside the workspace "
                    f"{c.workspace.lo}..{c.workspace.hi}; choose another action or widen the workspace in the config"
                )
        poses = {name: pose_to_matrix(self._pose(p)) for name, p in points.items()}
        self.kinematics.check_reachable(poses)
        return points

    def pull(self, command: PullCommand) -> PullResult:
        c = self.config
        check_press_force(command.press_force_n, c.hard_force_limit_n)
        points = self.plan_pull(command)  # refuses before any motion
        self._raise_if_stopped("before a pull")
        times: list[float] = []
        forces: list[float] = []
        tcps: list[np.ndarray] = []
        contact = False
        slid = 0.0
        try:
            self._checked(self.control.moveL, self._pose(points["approach"]), c.move_speed_m_s, c.move_accel_m_s2)
            self.control.zeroFtSensor()
            down = [0.0, 0.0, -c.contact_speed_m_s, 0.0, 0.0, 0.0]
            contact = bool(self._checked(self.control.moveUntilContact, down, [0.0, 0.0, -1.0, 0.0, 0.0, 0.0], c.move_accel_m_s2))
            if not contact:
                raise ArmError("moveUntilContact returned without contact")
            contact_z = float(self.receive.getActualTCPPose()[2])
            direction = points["slide end"][:2] - points["press"][:2]
            length = float(np.linalg.norm(direction))
            unit = direction / max(length, 1e-12)
            start_xy = np.asarray(self.receive.getActualTCPPose()[:2])
            selection = [0, 0, 1, 0, 0, 0]
            wrench = [0.0, 0.0, -command.press_force_n, 0.0, 0.0, 0.0]
            limits = [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]
            velocity = [float(unit[0] * c.slide_speed_m_s), float(unit[1] * c.slide_speed_m_s), 0.0, 0.0, 0.0, 0.0]
            t_begin = self._clock()
            # Bounded in time and in control periods: a tip held back by cloth never slides on forever.
            max_time_s = length / c.slide_speed_m_s * c.slide_time_factor + c.slide_time_margin_s
            max_periods = int(np.ceil(max_time_s / c.period_s))
            for _ in range(max_periods + 1):
                t_period = self.control.initPeriod()
                self.control.forceMode([0.0] * 6, selection, wrench, 2, limits)
                self.control.speedL(velocity, c.slide_accel_m_s2, c.period_s)
                self.control.kickWatchdog()
                pose = np.asarray(self.receive.getActualTCPPose())
                force = np.asarray(self.receive.getActualTCPForce())
                times.append(self._clock() - t_begin)
                forces.append(float(abs(force[2])))
                tcps.append(pose[:3])
                state = self.stop_state()
                if state is not None:
                    raise ArmError(f"the robot went into {state} during the slide; the pull was aborted")
                if np.linalg.norm(force[:3]) > c.hard_force_limit_n:
                    raise ForceLimitError(
                        f"measured force {np.linalg.norm(force[:3]):.1f} N exceeded the hard limit {c.hard_force_limit_n:.1f} N; "
                        "the slide was aborted and the tip lifted"
                    )
                if not c.workspace.contains(pose, margin=0.005) or pose[2] < contact_z - c.max_press_travel_m:
                    raise SafetyError(f"the TCP left the workspace at ({pose[0]:.3f}, {pose[1]:.3f}, {pose[2]:.3f}) m; the slide was aborted")
                slid = float(np.dot(pose[:2] - start_xy, unit))
                if slid >= length:
                    break
                if self._clock() - t_begin > max_time_s:
                    raise SafetyError(f"the slide took over {max_time_s:.1f} s for {length:.3f} m (slid {slid:.3f} m); "
                                      "aborted and the tip lifted")
                self.control.waitPeriod(t_period)
            else:
                raise SafetyError(f"the slide did not finish in {max_periods} control periods (slid {slid:.3f} of "
                                  f"{length:.3f} m); aborted and the tip lifted")
            self.control.forceModeStop()
            lift = self.tcp_pose()[:3, 3] + np.array([0.0, 0.0, c.approach_height_m])
            self._checked(self.control.moveL, self._pose(lift), c.move_speed_m_s, c.move_accel_m_s2)
            self.move_clear()
        except BaseException as exc:  # Ctrl-C and SystemExit too: the tip must never be left pressing
            self._abort()
            if isinstance(exc, RuntimeError):
                raise ArmError(f"lost the connection to the UR during the pull ({exc}); check the network, then reconnect") from None
            raise
        return PullResult(contact, True, slid, np.asarray(times), np.asarray(forces), np.asarray(tcps).reshape(-1, 3),
                          self.last_plan_note)

    def _abort(self) -> None:
        """The safe state: force mode off first, then stop, then lift straight up from where the tip is.

        Never raises. ``self.safe_state`` says what was reached (force mode off, lifted).
        """
        state = {"force_mode_off": False, "lifted": False}
        try:
            self.control.forceModeStop()
            state["force_mode_off"] = True
        except Exception:
            pass  # a lost connection: the RTDE watchdog ends force mode on the robot
        try:
            self.control.speedStop(self.config.slide_accel_m_s2)
        except Exception:
            pass
        try:
            if self.stop_state() is None:
                pose = np.asarray(self.receive.getActualTCPPose())
                lift = pose[:3] + np.array([0.0, 0.0, self.config.approach_height_m])  # the same x, y: straight up
                state["lifted"] = self.control.moveL(self._pose(lift), self.config.move_speed_m_s,
                                                     self.config.move_accel_m_s2) is not False
        except Exception:
            pass
        self.safe_state = state
