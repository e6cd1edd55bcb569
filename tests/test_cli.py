import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "robot_app.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )


def test_every_command_has_help():
    for args in (["--help"], ["sim", "--help"], ["sim", "show", "--help"], ["sim", "pull", "--help"], ["bench", "sim", "--help"]):
        result = run_cli(*args)
        assert result.returncode == 0, result.stderr
        assert "Usage" in result.stdout


def test_sim_show_writes_the_three_panels_and_prints_coverage(tmp_path):
    out = tmp_path / "scene.png"
    result = run_cli("sim", "show", "--garment", "towel", "--difficulty", "easy", "--seed", "3", "--out", str(out))
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(out))
    assert image.shape == (480, 3 * 640, 3)
    state = float(result.stdout.split("coverage (simulator state)")[1].split()[0])
    image_cov = float(result.stdout.split("coverage (image mask)")[1].split()[0])
    assert 0.4 < state < 1.0 and abs(state - image_cov) < 0.02


def test_sim_pull_on_a_user_outline_reports_the_change(tmp_path):
    garment = tmp_path / "square.json"
    garment.write_text(json.dumps({"name": "napkin", "polygon_m": [[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4]]}))
    out = tmp_path / "pull.png"
    # Flat napkin at the image centre; pull 10 cm to the right from its middle.
    result = run_cli(
        "sim", "pull", "--garment-file", str(garment), "--difficulty", "flat", "--x", "320", "--y", "240",
        "--theta", "0", "--distance", "0.1", "--out", str(out),
    )
    assert result.returncode == 0, result.stderr
    assert "contact yes" in result.stdout and "coverage" in result.stdout
    assert cv2.imread(str(out)).shape == (480, 2 * 640, 3)


def test_bad_garment_file_is_a_clear_error_not_a_traceback(tmp_path):
    bad = tmp_path / "bowtie.json"
    bad.write_text(json.dumps({"polygon_m": [[0, 0], [0.4, 0.4], [0.4, 0], [0, 0.4]]}))
    result = run_cli("sim", "show", "--garment-file", str(bad), "--out", str(tmp_path / "x.png"))
    assert result.returncode == 2
    assert "not a simple closed polygon" in result.stderr
    assert "Traceback" not in result.stderr


def test_action_field_policy_without_a_checkpoint_says_how_to_get_one(tmp_path):
    result = run_cli("run-trial", "--policy", "action_field", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "t"))
    assert result.returncode == 2
    assert "does not exist" in result.stderr and "robot-app train" in result.stderr


def test_calibrate_board_then_hand_eye_and_verify_on_the_simulated_cell(tmp_path):
    board = run_cli("calibrate", "board", "--out", str(tmp_path / "board.pdf"), "--squares-x", "6", "--squares-y", "5")
    assert board.returncode == 0, board.stderr
    cal = tmp_path / "cal.json"
    solved = run_cli("calibrate", "hand-eye", "--auto", "--yes", "--poses", "8", "--board", str(tmp_path / "board.json"),
                     "--out", str(cal), "--views", str(tmp_path / "views"))
    assert solved.returncode == 0, solved.stderr
    off_mm = float(solved.stdout.split("off the scene's truth by")[1].split()[0])
    assert off_mm < 2.0
    assert (tmp_path / "views" / "calibration.rrd").stat().st_size > 0
    verified = run_cli("calibrate", "verify", "--calibration", str(cal))
    assert verified.returncode == 0, verified.stderr
    assert float(verified.stdout.split("mean")[-1].split()[0]) < 1.0
    cal.write_text("{")
    broken = run_cli("calibrate", "verify", "--calibration", str(cal))
    assert broken.returncode == 2 and "corrupt" in broken.stderr


def test_run_trial_on_a_missing_cell_config_fails_clearly(tmp_path):
    result = run_cli("run-trial", "--cell", str(tmp_path / "cell.toml"))
    assert result.returncode == 2
    assert "cell config" in result.stderr and "not found" in result.stderr


def test_flat_area_measured_on_the_simulated_cell_matches_the_garment(tmp_path):
    result = run_cli("camera", "flat-area", "--from-sim", "--garment", "towel")
    assert result.returncode == 0, result.stderr
    measured = float(result.stdout.split("flat area")[1].split()[0])
    truth = float(result.stdout.split("own:")[1].split()[0])
    assert measured == pytest.approx(truth, rel=0.02)


def test_bench_policy_reports_both_runtimes_flops_and_the_machine_rates():
    result = run_cli("bench", "policy", "--untrained", "--repeats", "2", "--threads", "1")
    assert result.returncode == 0, result.stderr
    rows = {tuple(line.split()[:2]): line.split() for line in result.stdout.splitlines()
            if line.split()[:1] in (["action_field"], ["af_single"], ["spatial_map"])}
    assert {("action_field", "torch"), ("action_field", "openvino"), ("af_single", "openvino")} <= set(rows)
    for (name, backend), row in rows.items():
        decision_ms, network_ms, flops, rate, of_bf16 = (float(row[i]) for i in (4, 6, 7, 8, 11))
        # Rates only: their ratio to the bf16 peak is a benchmark figure, and a busy machine moves it.
        assert decision_ms > 0 and network_ms > 0 and rate > 0 and of_bf16 > 0
    # The default runs the image and its three mirrors in one batch: four times the one-image FLOPs.
    assert float(rows[("af_single", "torch")][7]) == pytest.approx(float(rows[("action_field", "torch")][7]) / 4, rel=0.01)
    assert "spatial action map / action_field on openvino" in result.stdout
    assert "action_field: torch / openvino" in result.stdout


def test_a_checkpoint_trained_for_the_other_task_is_named_before_the_trial(tmp_path):
    from policies.checkpoint import task_mismatch_note, trained_task

    checkpoints = ROOT / "policies" / "checkpoints"
    assert trained_task(checkpoints / "action_field.pt") == "smooth"
    assert trained_task(checkpoints / "action_field_align.pt") == "align"
    assert task_mismatch_note(checkpoints / "action_field_align.pt", "align") is None
    result = run_cli("run-trial", "--checkpoint", str(checkpoints / "action_field_align.pt"), "--max-actions", "0",
                     "--out", str(tmp_path / "t"))
    assert result.returncode == 0, result.stderr
    assert "was trained for --task align" in result.stderr and "this run is --task smooth" in result.stderr
