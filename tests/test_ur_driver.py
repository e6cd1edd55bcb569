import numpy as np
import pytest

from drivers.errors import ArmError, SafetyError
from drivers.types import PullCommand
from drivers.ur_arm import URArm
from mock_hardware.ur_standin import T_WORLD_BASE, FaultPlan, SimRTDE, standin_clock, standin_config, standin_interfaces


def _edge_command(cell, press=3.0, distance=0.12, k=3):
    verts = cell.vertices
    centre = verts[:, :2].mean(axis=0)
    far = np.argsort(-np.linalg.norm(verts[:, :2] - centre, axis=1))[k]
    out = verts[far, :2] - centre
    out /= np.linalg.norm(out)
    start_world = np.append(verts[far, :2] - 0.03 * out, [0.0, 1.0])
    start_base = (np.linalg.inv(T_WORLD_BASE) @ start_world)[:3]
    return PullCommand(start_base, np.array([out[0], out[1], 0.0]), distance, press)


def _arm(cell, faults=None, **config):
    standin = SimRTDE(cell, faults)
    # The robot's clock is the stand-in's simulation time: a busy computer slows the physics, not the robot.
    arm = URArm(standin_config(**config), standin_interfaces(standin), sleep=lambda s: None, clock=standin_clock(standin))
    arm.connect()
    return arm, standin


def test_ur_pull_through_the_standin_moves_the_cloth_with_a_limited_press(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[2])
    before = cell.vertices.copy()
    arm, standin = _arm(cell)
    steps: list[float] = []
    step = cell.step
    cell.step = lambda n=1: (steps.append(cell.dt), step(n))[1]  # what timestep each step is taken at
    try:
        result = arm.pull(_edge_command(cell))
    finally:
        del cell.step
    # Streamed commands cannot be run again at a finer step, so the stand-in moves the cell at 3 ms,
    # and leaves it at its own 6 ms.
    assert steps and set(steps) == {0.003} and cell.dt == 0.006
    moved = np.linalg.norm(cell.vertices[:, :2] - before[:, :2], axis=1)
    assert result.completed and result.contact_made
    assert result.distance_slid_m == pytest.approx(0.12, abs=0.02)
    assert moved.max() > 0.05
    assert np.median(result.force_n) == pytest.approx(3.0, abs=1.0)
    assert result.max_force_n < arm.config.hard_force_limit_n
    assert not standin.force_mode_active and not cell.in_force_mode
    assert arm.tcp_pose()[2, 3] > 0.2  # back at the clear pose
    assert {"moveUntilContact", "forceMode", "speedL", "forceModeStop", "zeroFtSensor"} <= set(standin.log)


@pytest.mark.parametrize(
    "faults, error, message",
    [
        (FaultPlan(protective_stop_after_periods=10), ArmError, "protective stop"),
        (FaultPlan(force_spike_after_periods=10), SafetyError, "exceeded the hard limit"),
        (FaultPlan(lose_connection_after_calls=150), ArmError, "lost the connection"),
    ],
)
def test_each_fault_stops_force_mode_releases_the_press_and_says_what_happened(hard_tshirt_snapshots, faults, error, message):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[2])
    arm, standin = _arm(cell, faults)
    with pytest.raises(error, match=message):
        arm.pull(_edge_command(cell))
    assert not standin.force_mode_active and not cell.in_force_mode
    cell.step(20)
    assert cell.tip_contact_force()[2] < 1.0  # not pressing any more
    if isinstance(faults.force_spike_after_periods, int):
        assert cell.tcp_xyz[2] > 0.03  # the robot could still move: the tip was lifted


def test_targets_outside_the_workspace_or_reach_are_refused_before_any_motion(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[0])
    arm, standin = _arm(cell)
    standin.log.clear()
    outside = PullCommand(np.array([0.9, -0.6, 0.0]), np.array([1.0, 0, 0]), 0.1, 3.0)
    with pytest.raises(SafetyError, match="outside the workspace"):
        arm.pull(outside)
    from drivers.ur_arm import Workspace

    wide, standin2 = _arm(cell, workspace=Workspace((-3, -3, -0.1), (3, 3, 1)))
    standin2.log.clear()
    with pytest.raises(SafetyError, match="out of reach"):
        wide.pull(PullCommand(np.array([1.6, -0.6, 0.0]), np.array([1.0, 0, 0]), 0.1, 3.0))
    with pytest.raises(SafetyError, match="hard limit"):
        arm.pull(PullCommand(np.array([0.0, -0.6, 0.0]), np.array([1.0, 0, 0]), 0.1, 99.0))
    moves = {"moveL", "moveUntilContact", "forceMode", "speedL"}
    assert not moves & set(standin.log) and not moves & set(standin2.log)


def test_connect_errors_say_what_to_do(hard_tshirt_snapshots):
    cell, _ = hard_tshirt_snapshots
    tries = []

    def unreachable(ip):
        tries.append(ip)
        raise RuntimeError("Timeout connecting to UR dashboard server")

    with pytest.raises(ArmError, match="Remote Control mode"):
        URArm(standin_config(connect_retries=3), unreachable, sleep=lambda s: None).connect()
    assert len(tries) == 3
    stopped = SimRTDE(cell)
    stopped.protective_stop = True
    with pytest.raises(ArmError, match="protective stop"):
        URArm(standin_config(), standin_interfaces(stopped)).connect()
    idle = SimRTDE(cell)
    idle.program_running = False
    with pytest.raises(ArmError, match="Remote Control"):
        URArm(standin_config(), standin_interfaces(idle)).connect()


def test_calibration_moves_refuse_unreachable_poses_and_freedrive_uses_teach_mode(hard_tshirt_snapshots):
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[0])
    arm, standin = _arm(cell)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.1, -0.6, 0.35]
    arm.move_to(T, speed_m_s=0.05)
    np.testing.assert_allclose(arm.tcp_pose()[:3, 3], T[:3, 3], atol=0.003)
    outside = T.copy()
    outside[2, 3] = 0.9  # above the workspace box
    with pytest.raises(SafetyError, match="outside the workspace or out of reach"):
        arm.move_to(outside)
    arm.freedrive(True)
    assert standin.teach_mode
    arm.freedrive(False)
    assert not standin.teach_mode


def test_a_slide_leaving_the_workspace_is_cut_at_its_edge_or_refused_when_too_short():
    from dataclasses import replace

    config = standin_config()
    hi_x = config.workspace.hi[0]
    arm = URArm(config, interfaces=lambda ip: (None, None))  # planning only: nothing connects or moves
    outwards = np.array([1.0, 0.0, 0.0])
    points = arm.plan_pull(PullCommand(np.array([hi_x - 0.15, -0.6, 0.0]), outwards, 0.4, 3.0))
    assert points["slide end"][0] == pytest.approx(hi_x - config.workspace_margin_m)
    assert config.workspace.contains(points["lift"])
    assert "shortened from 0.400 m to 0.140 m" in arm.last_plan_note
    # Inside already: nothing changes and no note.
    points = arm.plan_pull(PullCommand(np.array([hi_x - 0.15, -0.6, 0.0]), outwards, 0.1, 3.0))
    assert points["slide end"][0] == pytest.approx(hi_x - 0.05) and arm.last_plan_note == ""
    # Less than min_slide_m would remain: refused.
    with pytest.raises(SafetyError, match="slide end point .* outside the workspace"):
        arm.plan_pull(PullCommand(np.array([hi_x - 0.03, -0.6, 0.0]), outwards, 0.4, 3.0))
    strict = URArm(replace(config, shorten_to_workspace=False), interfaces=lambda ip: (None, None))
    with pytest.raises(SafetyError, match="slide end point"):
        strict.plan_pull(PullCommand(np.array([hi_x - 0.15, -0.6, 0.0]), outwards, 0.4, 3.0))
