"""A trial ends safe whatever ends it, refuses bad input before anything moves, and keeps its record."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from calibration.calibration_file import CellCalibration
from calibration.plane import TablePlane
from drivers.errors import CalibrationError, ConfigError, PolicyError, SafetyError, TrialInterrupted
from drivers.types import CameraIntrinsics
from policies.checkpoint import load_checkpoint
from policies.heuristic import HeuristicPolicy
from robot_app.cell_config import RealCellConfig
from robot_app.trial_cli import resolve_press_force
from robot_app.sim_setup import make_sim_cell
from robot_app.trial_safety import sigterm_raises
from robot_app.trial_setup import SimTrialSetup, runner_on_cell
from trials.record import read_record
from trials.runner import TrialConfig
from trials.stopping import StopRule

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robot_app.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "MUJOCO_GL": "egl"})


def _ur_sim_trial(tmp_path, fault: str | None, **config):
    cell = make_sim_cell("tshirt", None, "easy", 3)
    setup = SimTrialSetup(garment="tshirt", difficulty="easy", seed=3, arm="ur-sim", inject=(fault,) if fault else ())
    trial = TrialConfig(stop=StopRule(max_actions=2, plateau_actions=0, target_value=None), rerun=False, **config)
    runner = runner_on_cell(cell, setup, HeuristicPolicy(), tmp_path / "t", trial)
    return runner, runner.arm.standin, cell


# fault -> (error the trial ends with, words of its stop reason, the robot can still move)
FAULTS = {
    "protective-stop@1": ("ArmError", "protective stop", False),
    "force-spike@1": ("ForceLimitError", "force limit", True),
    "disconnect@1": ("ArmError", "lost the connection", False),
    "interrupt@1": ("KeyboardInterrupt", "interrupted: Ctrl-C", True),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_every_fault_ends_the_trial_with_force_mode_off_the_tip_up_and_the_cause_recorded(tmp_path, fault):
    error, words, can_move = FAULTS[fault]
    runner, standin, cell = _ur_sim_trial(tmp_path, fault)
    with pytest.raises(BaseException) as raised:
        runner.run()
    assert type(raised.value).__name__ == error
    assert not standin.force_mode_active and not cell.in_force_mode
    record = read_record(tmp_path / "t")
    assert words in record.stop_reason
    assert len(record.steps) == 1  # the first pull never finished: no second press from a stale image
    # The driver could stop force mode itself unless the connection was gone (then the robot's watchdog did).
    assert record.end["abort"]["force_mode_off"] == (not fault.startswith("disconnect"))
    table_z = cell.surface_height_m(cell.tip_xyz[:2]) + cell.physics.tip_radius_m
    if can_move:
        # Lifted straight up, then to the clear pose, then disconnected.
        assert record.end["abort"]["lifted"] and record.end["cleared"]
        assert cell.tip_xyz[2] > 0.2 and not standin.connected
    else:
        # A stopped or unreachable robot holds where it is, no longer pressing; the record says why it did not clear.
        assert not record.end["cleared"] and record.end["clear_error"]
        assert cell.tip_xyz[2] >= table_z - 0.01


def test_a_force_limit_can_instead_reobserve_and_go_on(tmp_path):
    runner, standin, cell = _ur_sim_trial(tmp_path, "force-spike@1", reobserve_after_force_limit=True)
    result = runner.run()
    record = read_record(tmp_path / "t")
    assert result.actions == 2 and record.end["cleared"]
    kinds = [json.loads(line)["kind"] for line in (tmp_path / "t" / "trial.jsonl").read_text().splitlines()]
    assert "force_limit" in kinds


def test_a_camera_lost_between_pulls_ends_the_trial_with_the_arm_clear_and_the_steps_kept(tmp_path):
    from drivers.errors import CameraError

    runner, standin, cell = _ur_sim_trial(tmp_path, None)
    capture, captures = runner.camera.capture, []

    def unplugged_after_the_first_pull():
        captures.append(1)
        if len(captures) == 2:  # the frame before the second pull
            raise CameraError("no frame within 5 s; check the USB 3 cable")
        return capture()

    runner.camera.capture = unplugged_after_the_first_pull
    with pytest.raises(CameraError):
        runner.run()
    record = read_record(tmp_path / "t")
    assert record.stop_reason == "error: no frame within 5 s; check the USB 3 cable"
    assert len(record.steps) == 1 and record.steps[0]["coverage"] is not None  # the finished pull is kept
    assert record.end["cleared"] and not standin.force_mode_active and not standin.connected
    assert cell.tip_xyz[2] > 0.2


@pytest.mark.parametrize("fault, code, words", [
    ("protective-stop@2", 2, "protective stop"),
    ("force-spike@2", 2, "exceeded the hard limit"),
    ("disconnect@2", 2, "lost the connection"),
    ("interrupt@2", 130, "interrupted"),
])
def test_the_cli_injects_each_fault_and_reports_it_with_its_exit_code(tmp_path, fault, code, words):
    out = tmp_path / "t"
    result = run_cli("run-trial", "--arm", "ur-sim", "--policy", "heuristic", "--difficulty", "easy", "--seed", "3",
                     "--max-actions", "2", "--inject", fault, "--out", str(out))
    assert result.returncode == code, result.stdout + result.stderr
    assert words in result.stderr and "Traceback" not in result.stderr
    record = read_record(out)
    assert len(record.steps) == 2 and record.end is not None  # the first pull's step, and the end line


def test_calibrate_verify_on_a_folder_says_so(tmp_path):
    result = run_cli("calibrate", "verify", "--calibration", str(tmp_path))
    assert result.returncode == 2 and "is a folder" in result.stderr and "Traceback" not in result.stderr


def test_a_sigterm_that_lands_inside_library_code_catching_exception_still_stops_the_trial():
    # rerun's logging calls catch Exception and warn; SIGTERM arriving there must still reach the runner.
    # In a child process of its own: a handler that failed would kill it, not the test worker.
    code = """
import os, signal, time
from robot_app.trial_safety import TrialInterrupted, sigterm_raises
swallowed = False
try:
    with sigterm_raises():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5.0)  # the handler runs here, in the main thread
        except Exception:
            swallowed = True
except TrialInterrupted as exc:
    print("stopped:", exc)
print("swallowed" if swallowed else "not swallowed")
"""
    child = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert child.returncode == 0, child.stderr
    assert "stopped: SIGTERM" in child.stdout and "not swallowed" in child.stdout


def test_sigterm_ends_a_trial_in_its_safe_state_with_the_record_closed(tmp_path):
    out = tmp_path / "t"
    proc = subprocess.Popen([sys.executable, "-m", "robot_app.cli", "run-trial", "--policy", "heuristic", "--seed", "4",
                             "--max-actions", "10", "--plateau-actions", "0", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MUJOCO_GL": "egl"})
    deadline = time.time() + 240
    while time.time() < deadline and not (out / "trial.jsonl").exists() or \
            (out / "trial.jsonl").read_text().count('"kind": "step"') < 2:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert "SIGTERM" in stderr and "Traceback" not in stderr
    record = read_record(out)
    assert record.stop_reason.startswith("interrupted: SIGTERM") and record.end["cleared"]


@pytest.mark.parametrize("args, words", [
    (["--press-force", "-3"], "outside (0, 15] N"),
    (["--press-force", "1000"], "outside (0, 15] N"),
    (["--arm", "ur-sim", "--press-force", "0"], "outside (0, 15] N"),
    (["--difficulty", "medium"], "not a difficulty"),
    (["--vertices", "100000"], "outside [30, 2000]"),
    (["--inject", "meteor@2", "--arm", "ur-sim"], "NAME@PULL"),
    (["--inject", "protective-stop@1"], "needs --arm ur-sim"),
])
def test_bad_arguments_are_refused_before_anything_is_built(tmp_path, args, words):
    result = run_cli("run-trial", "--out", str(tmp_path / "t"), *args)
    assert result.returncode != 0
    assert words in result.stdout + result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "t" / "trial.jsonl").exists()


def test_an_existing_trial_folder_is_refused_unless_overwritten(tmp_path):
    out = tmp_path / "t"
    out.mkdir()
    (out / "trial.jsonl").write_text('{"kind": "start", "trial_id": "old"}\n')
    result = run_cli("run-trial", "--policy", "heuristic", "--max-actions", "1", "--out", str(out))
    assert result.returncode == 2 and "already holds a trial" in result.stderr
    assert "old" in (out / "trial.jsonl").read_text()  # nothing recorded was lost
    result = run_cli("run-trial", "--policy", "heuristic", "--max-actions", "1", "--out", str(out), "--overwrite")
    assert result.returncode == 0, result.stderr
    record = read_record(out)
    assert record.start["trial_id"] != "old" and not record.skipped
    (tmp_path / "file").write_text("x")
    result = run_cli("run-trial", "--out", str(tmp_path / "file"))
    assert result.returncode == 2 and "is a file" in result.stderr


def test_the_press_force_comes_from_the_arm_configuration_unless_given(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text('[camera]\nserial = "1"\n[arm]\nip = "10.0.0.2"\npress_force_n = 7.5\nhard_force_limit_n = 20.0\n'
                    '[calibration]\nfile = "c.json"\n[segmentation]\nbackground = "b.npz"\n')
    real = RealCellConfig.load(path)
    assert resolve_press_force(None, "sim", real) == 7.5
    assert resolve_press_force(12.0, "sim", real) == 12.0
    with pytest.raises(SafetyError, match="outside"):
        resolve_press_force(25.0, "sim", real)
    assert resolve_press_force(None, "ur-sim", None) == 3.0


def test_the_configured_press_force_is_the_one_that_reaches_the_arm(tmp_path):
    cell = make_sim_cell("tshirt", None, "easy", 3)
    setup = SimTrialSetup(garment="tshirt", difficulty="easy", seed=3, arm="ur-sim")
    config = TrialConfig(press_force_n=resolve_press_force(None, "ur-sim", None),
                         stop=StopRule(max_actions=1, plateau_actions=0, target_value=None), rerun=False)
    runner_on_cell(cell, setup, HeuristicPolicy(), tmp_path / "t", config).run()
    step = read_record(tmp_path / "t").steps[1]
    assert step["command"]["press_force_n"] == 3.0
    assert 1.5 < np.median([f for f in [step["pull"]["max_force_n"]]]) < 15.0


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["intrinsics"].update(fx=0.0), "focal lengths must be positive"),
    (lambda d: d["intrinsics"].update(fy=-600.0), "focal lengths must be positive"),
    (lambda d: d["T_camera"][0].__setitem__(3, float("nan")), "finite"),
    (lambda d: d["T_camera"].__setitem__(0, [-1.0, 0.0, 0.0, 0.0]), "proper rotation"),
    (lambda d: d["intrinsics"].update(cx="middle"), "damaged"),
])
def test_calibration_values_are_checked_when_loaded(tmp_path, edit, words):
    good = CellCalibration("1", "ur", "eye_to_hand", np.eye(4), CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0),
                           TablePlane())
    data = good.to_json()
    edit(data)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=words):
        CellCalibration.load(path)


def test_a_cell_config_with_a_missing_calibration_or_wrong_types_fails_before_connecting(tmp_path):
    base = '[camera]\nserial = "1"\n[arm]\nip = "10.0.0.2"\n{arm}\n[calibration]\nfile = "c.json"\n[segmentation]\nbackground = "b.npz"\n'
    path = tmp_path / "cell.toml"
    path.write_text(base.format(arm='press_force_n = "five"'))
    with pytest.raises(ConfigError, match="press_force_n = 'five' must be a number"):
        RealCellConfig.load(path).check_files()
    path.write_text(base.format(arm="press_force_n = 40.0"))
    with pytest.raises(ConfigError, match="press_force_n"):
        RealCellConfig.load(path).check_files()
    path.write_text(base.format(arm=""))
    with pytest.raises(CalibrationError, match="not found"):
        RealCellConfig.load(path).check_files()
    result = run_cli("run-trial", "--cell", str(path), "--policy", "heuristic", "--out", str(tmp_path / "t"))
    assert result.returncode == 2 and "c.json not found" in result.stderr and "Traceback" not in result.stderr


class _Payload:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_a_checkpoint_cannot_run_code_and_an_unreadable_one_is_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    crafted = tmp_path / "crafted.pt"
    torch.save({"format": 1, "model": _Payload()}, crafted)
    with pytest.raises(PolicyError, match="crafted.pt"):
        load_checkpoint(crafted)
    assert not (tmp_path / "pwned").exists()
    for name, content in (("random.pt", np.random.default_rng(0).bytes(4096)), ("text.pt", b"not a checkpoint\n"),
                          ("pickle.pt", pickle.dumps({"a": 1}))):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(PolicyError, match=name):
            load_checkpoint(tmp_path / name)


def test_replay_reads_every_valid_line_of_a_damaged_record_and_names_the_rest(tmp_path):
    out = tmp_path / "t"
    out.mkdir()
    lines = [{"kind": "start", "trial_id": "a", "policy": "heuristic"},
             {"kind": "step", "step": 0, "coverage": 0.5, "timings_ms": {}},
             "\x00\x01 binary junk",
             {"kind": "step", "step": 1},  # no coverage
             {"kind": "step", "step": 2, "coverage": 0.62, "timings_ms": {"policy": "fast"}},
             '{"kind": "end", "stop_re']
    (out / "trial.jsonl").write_text("\n".join(l if isinstance(l, str) else json.dumps(l) for l in lines) + "\n")
    record = read_record(out)
    assert [s["step"] for s in record.steps] == [0, 2]
    assert [n for n, _ in record.skipped] == [3, 4, 6]
    result = run_cli("replay", str(out), "--summary")
    assert result.returncode == 0, result.stderr
    assert "skipped line 3" in result.stderr and "skipped line 4" in result.stderr
    assert "0.620" in result.stdout and "+0.120" in result.stdout


def test_a_recording_cut_short_by_sigkill_is_repaired_with_every_finished_step(tmp_path):
    from tests.test_trial import rrd_rows
    from trials.recording_repair import recording_is_complete

    out = tmp_path / "t"
    proc = subprocess.Popen([sys.executable, "-m", "robot_app.cli", "run-trial", "--policy", "heuristic", "--seed", "4",
                             "--plateau-actions", "0", "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "MUJOCO_GL": "egl"})
    deadline = time.time() + 240
    while time.time() < deadline and (not (out / "trial.jsonl").exists()
                                      or (out / "trial.jsonl").read_text().count('"kind": "step"') < 3):
        time.sleep(0.2)
    proc.kill()
    proc.wait()
    steps = len(read_record(out).steps)
    assert steps >= 3 and not recording_is_complete(out / "trial.rrd")
    result = run_cli("replay", str(out), "--repair")
    assert result.returncode == 0, result.stderr
    assert "had no footer" in result.stderr and (out / "trial.incomplete.rrd").exists()
    assert recording_is_complete(out / "trial.rrd")
    assert rrd_rows(out / "trial.rrd")["/camera/rgb"] >= steps  # every step the record finished is in the recording
