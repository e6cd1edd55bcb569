"""The force-limited pull primitive, executed by the simulated tip.

Descend at the start point until the tip touches, then press with a set
force (force mode on z) and slide in a straight line in x, y,
lift, and let the cloth settle. The same sequence the UR driver runs with
``moveUntilContact`` and force mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.types import DEFAULT_PRESS_FORCE_N, PullResult
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.refine import run_refined


@dataclass(frozen=True)
class SimPullConfig:
    press_force_n: float = DEFAULT_PRESS_FORCE_N
    # Contact is declared at this force during the descent (moveUntilContact).
    contact_force_n: float = 1.0
    # Abort the slide when the press (normal) force exceeds this.
    hard_force_limit_n: float = 15.0
    approach_clearance_m: float = 0.01  # above the garment under the start point
    descend_speed_m_s: float = 0.25
    slide_speed_m_s: float = 0.4
    lift_height_m: float = 0.04
    # Settling after the lift: the cloth has mostly stopped within 0.3 s at
    # this table friction; longer buys < 0.005 coverage.
    settle_time_s: float = 0.3
    settle_speed_m_s: float = 0.02
    # Below the table by this much without contact: nothing to press on.
    max_overtravel_m: float = 0.005
    # Low enough that the tip follows the cloth down a fold within a step or two.
    force_mode_damping_n_s_m: float = 5.0
    # The force a wrist sensor reports is low-pass filtered; so is this one.
    force_filter_s: float = 0.03
    # A pull moves cloth at well under 1 m/s; much faster means the contact solver
    # blew up (the tip squeezing many stacked layers of a tall pile).
    # (Single vertices jitter at 2-4 m/s in some tall piles without harm;
    # the fling that motivated this check reached 7.4 m/s.)
    max_cloth_speed_m_s: float = 6.0


def sim_pull(
    cell: SimCell,
    start_xy_m: np.ndarray,
    theta_rad: float,
    distance_m: float,
    config: SimPullConfig = SimPullConfig(),
    settle: bool = True,
) -> PullResult:
    """Execute one pull on the table plane (world frame, z up).

    Run again at finer timesteps if it pushed a layer through another,
    pressed cloth into the table or blew up (mock_hardware/refine.py); a
    blow-up at the finest step raises SimulationError.
    """
    return run_refined(cell, lambda: _pull_once(cell, start_xy_m, theta_rad, distance_m, config, settle))


def _pull_once(
    cell: SimCell, start_xy_m: np.ndarray, theta_rad: float, distance_m: float, config: SimPullConfig, settle: bool
) -> PullResult:
    dt = cell.dt
    times: list[float] = []
    forces: list[float] = []
    tcps: list[np.ndarray] = []

    # First-order low-pass of the contact force, as a wrist F/T sensor's
    # reading is: single-step contact impulses are not press forces.
    alpha = min(1.0, dt / config.force_filter_s) if config.force_filter_s > 0 else 1.0
    filtered = np.zeros(3)

    def advance() -> np.ndarray:
        nonlocal filtered
        cell.step()
        if cell.max_vertex_speed() > config.max_cloth_speed_m_s:
            cell.position_mode()
            raise SimulationError(
                f"the cloth moved faster than {config.max_cloth_speed_m_s} m/s during the pull: the contact "
                "solver blew up (usually a press into a tall pile); this pull's outcome is not physical"
            )
        filtered = filtered + alpha * (cell.tip_contact_force() - filtered)
        times.append(float(cell.data.time))
        forces.append(float(filtered[2]))
        tcps.append(cell.tcp_xyz)
        return filtered

    start = np.asarray(start_xy_m, dtype=float)
    radius = cell.physics.tip_radius_m
    top = cell.surface_height_m(start) + config.approach_clearance_m + radius
    cell.teleport_tip(np.array([start[0], start[1], top]))

    # 1. Descend until contact (moveUntilContact), then press by force.
    setpoint = np.array([start[0], start[1], top])
    contact = False
    while cell.tcp_xyz[2] > -config.max_overtravel_m:
        setpoint[2] = max(setpoint[2] - config.descend_speed_m_s * dt, radius - 2 * config.max_overtravel_m)
        cell.set_tip_target(setpoint)
        if advance()[2] >= config.contact_force_n:
            contact = True
            break
        if setpoint[2] <= radius - 2 * config.max_overtravel_m and len(times) * dt > 1.0:
            break  # the servo has had time to get there: nothing under the tip
    if not contact:
        _lift_and_park(cell, config)
        return _result(False, False, 0.0, times, forces, tcps, "no contact: the tip went below the table surface without touching anything")
    cell.force_mode(config.press_force_n, config.force_mode_damping_n_s_m)
    for _ in range(int(0.05 / dt)):
        advance()

    # 2. Slide in x, y by position while z holds the press force.
    direction = np.array([np.cos(theta_rad), np.sin(theta_rad)])
    slide_start = cell.tcp_xyz[:2].copy()
    n = max(1, int(distance_m / config.slide_speed_m_s / dt))
    reason = ""
    for k in range(1, n + 1):
        setpoint[:2] = start + direction * distance_m * k / n
        cell.set_tip_target(setpoint)
        force = advance()
        if force[2] > config.hard_force_limit_n:
            reason = f"press force {force[2]:.1f} N exceeded the hard limit {config.hard_force_limit_n:.1f} N"
            break
    # Let the servo catch up with the last setpoint before lifting.
    if not reason:
        for _ in range(int(0.05 / dt)):
            advance()
    slid = float(np.linalg.norm(cell.tcp_xyz[:2] - slide_start))

    # 3. Lift, park out of view, settle.
    _lift_and_park(cell, config)
    if settle:
        cell.settle(max_time_s=config.settle_time_s, speed_tol_m_s=config.settle_speed_m_s, min_time_s=0.05)
    cell.forward()  # the refine rule judges where the cloth ended, not where the last step began
    return _result(True, not reason, slid, times, forces, tcps, reason)


def _lift_and_park(cell: SimCell, config: SimPullConfig) -> None:
    """Lift clear of every garment point near the tip, then park out of view.

    The park is a jump; made while the tip still touches a tall pile it
    would fling the garment, so the lift goes on until nothing is near.
    """
    cell.position_mode()
    xy = cell.tip_xyz[:2]
    radius = cell.physics.tip_radius_m
    clear = max(cell.tip_xyz[2] + config.lift_height_m, cell.surface_height_m(xy, radius_m=0.06) + radius + 0.01)
    speed = 0.5
    target = cell.tip_xyz
    while target[2] < clear:
        target[2] = min(clear, target[2] + speed * cell.dt)
        cell.set_tip_target(target)
        cell.step()
    cell.step(max(1, int(0.03 / cell.dt)))
    if cell.tip_touches_garment():
        cell.step(max(1, int(0.1 / cell.dt)))
    cell.park_tip()


def _result(
    contact: bool,
    completed: bool,
    slid: float,
    times: list[float],
    forces: list[float],
    tcps: list[np.ndarray],
    reason: str,
) -> PullResult:
    return PullResult(
        contact_made=contact,
        completed=completed,
        distance_slid_m=slid,
        time_s=np.asarray(times),
        force_n=np.asarray(forces),
        tcp_xyz=np.asarray(tcps).reshape(-1, 3),
        stop_reason=reason,
    )
