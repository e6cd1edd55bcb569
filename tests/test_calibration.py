"""Hand-eye calibration: board, detection, solvers, wizard, file, mapping.

The camera images are MuJoCo renders of the board on the simulated arm;
the solved camera pose is compared with the scene's own camera.
"""

import json
import re

import cv2
import numpy as np
import pytest

import mock_hardware  # noqa: F401  (MUJOCO_GL)
from calibration.board import BoardSpec, write_board
from calibration.calibration_file import CALIBRATION_VERSION, CellCalibration
from calibration.detection import detect_board
from calibration.hand_eye import calibrate, rotation_angle_deg
from calibration.plane import TablePlane, depth_to_points, fit_plane, height_map
from calibration.table_mapping import pixel_to_plane, table_to_pixel
from calibration.verify import grid_pixels, verify_sim
from calibration.wizard import ScriptedIO, WizardConfig, run_wizard
from drivers.errors import CalibrationError, ConfigError, SafetyError
from drivers.types import CameraIntrinsics
from mock_hardware.calibration_cell import CalibrationSceneConfig, SimBoardArm, SimBoardCamera, SimCalibrationCell


def _pose_error(T_a, T_b):
    return np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) * 1000, rotation_angle_deg(T_a[:3, :3].T @ T_b[:3, :3])


@pytest.fixture(scope="module")
def tilted_cell():
    cell = SimCalibrationCell(CalibrationSceneConfig(board=BoardSpec(), camera_tilt_deg=4.0))
    yield cell
    cell.close()


# --- board -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"marker_mm": 40.0}, "smaller than the square"),
        ({"dictionary": "DICT_NOPE"}, "unknown ArUco dictionary"),
        ({"squares_x": 2}, "at least 3x3"),
        ({"squares_x": 20, "squares_y": 20, "dictionary": "DICT_4X4_50"}, "holds 50 markers"),
    ],
)
def test_bad_board_settings_are_refused(kwargs, words):
    with pytest.raises(ConfigError, match=words):
        BoardSpec(**kwargs)


def test_board_pdf_is_printed_at_exact_millimetre_scale(tmp_path):
    spec = BoardSpec(squares_x=6, squares_y=4, square_mm=35.0, marker_mm=26.0)
    pdf, settings = write_board(spec, tmp_path / "board.pdf", margin_mm=10.0)
    box = re.search(rb"/MediaBox \[ *0 0 ([\d.]+) ([\d.]+) *\]", pdf.read_bytes())
    width_mm, height_mm = (float(v) / 72 * 25.4 for v in box.groups())
    assert width_mm == pytest.approx(6 * 35 + 20, abs=0.01) and height_mm == pytest.approx(4 * 35 + 20, abs=0.01)
    assert BoardSpec.load(settings) == spec
    png, _ = write_board(spec, tmp_path / "board.png", margin_mm=0.0, dpi=254)
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    # 254 dpi = 10 px per mm.
    assert image.shape == (4 * 35 * 10, 6 * 35 * 10)


def test_a_board_file_that_is_not_one_is_refused(tmp_path):
    path = tmp_path / "board.json"
    path.write_text(json.dumps({"squares_x": 5}))
    with pytest.raises(ConfigError, match="not a robot-app board file"):
        BoardSpec.load(path)


# --- detection -----------------------------------------------------------------------------
def test_detected_board_pose_matches_the_rendered_one(tilted_cell):
    arm = SimBoardArm(tilted_cell)
    rgb, _ = tilted_cell.render()
    detection = detect_board(rgb, tilted_cell.config.board, tilted_cell.intrinsics())
    truth = (np.linalg.inv(tilted_cell.config.T_world_camera()) @ tilted_cell.T_world_base @ arm.tcp_pose()
             @ tilted_cell.T_tcp_board)
    # The board frame is OpenCV's (origin at a corner); the body frame is the board's centre with z up.
    centre = detection.T_camera_board @ np.array([*np.array(tilted_cell.config.board.size_m) / 2, 0, 1])
    assert np.linalg.norm(centre[:3] - truth[:3, 3]) * 1000 < 1.0
    assert len(detection.ids) == tilted_cell.config.board.n_corners
    assert detection.reprojection_px < 0.5


def test_a_view_without_the_board_is_rejected_with_the_reason(tilted_cell):
    tilted_cell.hide_board()
    rgb, _ = tilted_cell.render()
    with pytest.raises(CalibrationError, match="only 0 of 24 board corners seen"):
        detect_board(rgb, tilted_cell.config.board, tilted_cell.intrinsics())


# --- solvers ---------------------------------------------------------------------------------
def _random_T(rng, t_scale, r_scale):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rng.normal(size=3) * r_scale)[0]
    T[:3, 3] = rng.normal(size=3) * t_scale
    return T


@pytest.mark.parametrize("mode", ["eye_to_hand", "eye_in_hand"])
def test_every_method_recovers_exact_synthetic_poses_and_the_outlier_is_dropped(mode):
    rng = np.random.default_rng(3)
    X, Y = _random_T(rng, 0.5, 1.0), _random_T(rng, 0.1, 1.0)
    tcp = [_random_T(rng, 0.3, 0.6) for _ in range(10)]
    if mode == "eye_to_hand":
        cam = [np.linalg.inv(X) @ A @ Y for A in tcp]
    else:
        cam = [np.linalg.inv(A @ X) @ Y for A in tcp]
    cam[4] = cam[4] @ _random_T(rng, 0.02, 0.05)  # one bad detection
    result = calibrate(mode, tcp, cam, np.array([0.14, 0.1, 0.0]))
    assert result.dropped_poses == [4]
    assert {s.method for s in result.all_methods} == {"tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"}
    for solution in result.all_methods:
        dt, dr = _pose_error(solution.X, X)
        assert dt < 0.01 and dr < 0.001, solution.method
    assert result.best.rms_translation_mm < 0.01


def test_too_few_poses_is_refused():
    with pytest.raises(CalibrationError, match="at least 5"):
        calibrate("eye_to_hand", [np.eye(4)] * 3, [np.eye(4)] * 3, np.zeros(3))


# --- the wizard on the simulated cell -------------------------------------------------------------
def _run(cell, answers, tmp_path, noise_mm=0.0, noise_deg=0.0, poses=10, auto=True, on_ask=None, name="run"):
    arm = SimBoardArm(cell, tcp_noise_mm=noise_mm, tcp_noise_deg=noise_deg, seed=1)
    camera = SimBoardCamera(cell)
    io = ScriptedIO(answers, on_ask=on_ask(arm) if on_ask else None)
    config = WizardConfig(auto=auto, poses=poses, out_dir=tmp_path / name)
    with camera:
        outcome = run_wizard(camera, arm, cell.config.board, io, config, tmp_path / name / "calibration.json", log_rerun=False)
    return outcome, io


def test_auto_wizard_recovers_the_camera_pose_and_noise_grows_the_residuals(tilted_cell, tmp_path):
    clean, io = _run(tilted_cell, ["c", "y"] + ["k"] * 10, tmp_path, name="clean")
    dt, dr = _pose_error(clean.calibration.T_camera, tilted_cell.config.T_base_camera_truth())
    assert dt < 2.0 and dr < 0.2
    assert any("<- used" in line for line in io.log)
    # The saved file is the one returned, for this camera and robot.
    loaded = CellCalibration.load(tmp_path / "clean" / "calibration.json", camera_serial="sim", robot_identity="sim")
    np.testing.assert_allclose(loaded.T_camera, clean.calibration.T_camera)
    assert loaded.table_plane.tilt_deg() < 0.2 and abs(loaded.table_plane.offset_m) < 0.002
    assert len(json.loads((tmp_path / "clean" / "poses.json").read_text())["poses"]) == 10

    noisy, _ = _run(tilted_cell, ["c", "y"] + ["k"] * 10, tmp_path, noise_mm=2.0, noise_deg=0.2, name="noisy")
    assert noisy.result.best.rms_translation_mm > 3 * clean.result.best.rms_translation_mm
    assert noisy.result.best.rms_rotation_deg > 1.5 * clean.result.best.rms_rotation_deg

    # The mapping the trial runner would use: pixel -> table, against the scene's truth.
    report = verify_sim(clean.calibration, tilted_cell, SimBoardArm(tilted_cell), grid_pixels(clean.calibration.intrinsics), 0.01)
    assert report.mean_mm < 1.0


def test_manual_wizard_with_retake_skip_and_a_rejected_view(tilted_cell, tmp_path):
    """The freedrive flow, a person scripted: they move the arm whenever asked to."""
    from calibration.poses import generate_poses

    def person(arm):
        poses = generate_poses(tilted_cell.start_pose(), 8, arm.reachable, seed=5)
        # The third pose they choose hides the board under the table: a rejected view.
        hidden = tilted_cell.start_pose()
        hidden[2, 3] -= 1.0
        queue = [poses[0], poses[1], hidden, *poses[2:]]

        def on_ask(question):
            assert arm.freedrive_active == ("move the arm" in question)
            if "move the arm" in question:
                arm.hand_guide(queue.pop(0))
        return on_ask

    answers = [
        "c", "k",        # pose 1 kept
        "c", "r", "k",   # pose 2 retaken, then kept
        "c", "s",        # pose 3: board not seen -> skip
        "c", "s",        # pose 4 seen but skipped by the person
        "c", "k", "c", "k", "c", "k",
        "f",             # asked to move to pose 8: enough kept, finish instead
    ]
    outcome, io = _run(tilted_cell, answers, tmp_path, auto=False, on_ask=person, poses=12)
    assert len(outcome.records) == 5
    assert any("view rejected (only 0 of 24" in line for line in io.log)
    views = sorted((tmp_path / "run").glob("view_*.png"))
    # Every capture is kept on disk: 5 kept + 1 retaken + 1 rejected + 1 skipped.
    assert len(views) == 8
    dt, dr = _pose_error(outcome.calibration.T_camera, tilted_cell.config.T_base_camera_truth())
    assert dt < 3.0 and dr < 0.3


def test_declining_to_move_saves_nothing(tilted_cell, tmp_path):
    with pytest.raises(CalibrationError, match="stopped before moving"):
        _run(tilted_cell, ["c", "n"], tmp_path)
    assert not (tmp_path / "run" / "calibration.json").exists()


def test_unreachable_move_is_refused(tilted_cell):
    arm = SimBoardArm(tilted_cell)
    far = tilted_cell.start_pose()
    far[:3, 3] += [3.0, 0.0, 0.0]
    with pytest.raises(SafetyError, match="out of reach"):
        arm.move_to(far)


# --- the calibration file --------------------------------------------------------------------------
def _calibration():
    return CellCalibration("123456", "ur5e:10.0.0.2", "eye_to_hand", np.eye(4), CameraIntrinsics(640, 480, 600, 600, 320, 240),
                           TablePlane.horizontal(0.0))


def test_calibration_file_refusals(tmp_path):
    path = _calibration().save(tmp_path / "cal.json")
    assert CellCalibration.load(path, camera_serial="123456", robot_identity="ur5e:10.0.0.2").camera_serial == "123456"
    with pytest.raises(CalibrationError, match="made for camera 123456, but camera 999 is connected"):
        CellCalibration.load(path, camera_serial="999")
    with pytest.raises(CalibrationError, match="made for robot"):
        CellCalibration.load(path, robot_identity="ur10e:10.0.0.3")
    data = json.loads(path.read_text())
    old = tmp_path / "old.json"
    old.write_text(json.dumps({**data, "version": CALIBRATION_VERSION - 1}))
    with pytest.raises(CalibrationError, match="older than"):
        CellCalibration.load(old)
    bent = tmp_path / "bent.json"
    bent.write_text(json.dumps({**data, "T_camera": (np.eye(4) * 2).tolist()}))
    with pytest.raises(CalibrationError, match="damaged"):
        CellCalibration.load(bent)
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text(path.read_text()[:100])
    with pytest.raises(CalibrationError, match="corrupt"):
        CellCalibration.load(corrupt)
    with pytest.raises(CalibrationError, match="not found"):
        CellCalibration.load(tmp_path / "missing.json")


# --- plane and mapping ------------------------------------------------------------------------------
def test_plane_fit_ignores_what_lies_on_the_table():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.5, 0.5, (3000, 2))
    normal = np.array([0.02, -0.01, 1.0]) / np.linalg.norm([0.02, -0.01, 1.0])
    z = (0.03 - normal[0] * xy[:, 0] - normal[1] * xy[:, 1]) / normal[2]
    points = np.column_stack([xy, z + rng.normal(0, 0.0005, len(z))])
    points[:800, 2] += rng.uniform(0.01, 0.08, 800)  # a garment pile
    plane = fit_plane(points)
    assert np.degrees(np.arccos(np.dot(plane.normal, normal))) < 0.1
    assert plane.offset_m == pytest.approx(0.03, abs=0.0005)


def test_depth_points_of_the_simulated_table_lie_on_it(tilted_cell):
    tilted_cell.hide_board()
    _, depth = tilted_cell.render()
    points = depth_to_points(depth, tilted_cell.intrinsics(), tilted_cell.config.T_base_camera_truth())
    assert np.abs(points[:, 2]).max() < 0.001


def test_a_height_map_reads_how_high_each_pixel_stands_above_the_table(tilted_cell):
    tilted_cell.hide_board()
    _, depth = tilted_cell.render()
    table = height_map(depth, tilted_cell.intrinsics(), tilted_cell.config.T_base_camera_truth())
    assert np.abs(table).max() < 0.001  # the tilted camera's bare table is flat
    # Looking straight down from 1.25 m at a table 3 cm up: a 5 cm block on it, and a hole in the depth.
    intr = CameraIntrinsics(64, 48, 60, 60, 32, 24)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 1.28
    depth = np.full((48, 64), 1.25, np.float32)
    depth[10:20, 30:40] = 1.20
    depth[40:, :5] = 0.0
    heights = height_map(depth, intr, T, TablePlane.horizontal(0.03))
    assert heights[15, 35] == pytest.approx(0.05, abs=1e-5)
    assert np.abs(heights[30:40, :]).max() < 1e-5
    assert (heights[40:, :5] == 0).all()


def test_pixel_table_round_trip_with_lens_distortion():
    intr = CameraIntrinsics(640, 480, 610, 612, 318, 243, (0.12, -0.25, 0.001, -0.0005, 0.1))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([np.pi - 0.05, 0.03, 0.0]))[0]
    T[:3, 3] = [0.1, -0.5, 1.2]
    plane = TablePlane((0.0, 0.0, 1.0), 0.01)
    for u, v in [(20, 30), (320, 240), (600, 450)]:
        p = pixel_to_plane(u, v, intr, T, plane)
        assert p[2] == pytest.approx(0.01)
        np.testing.assert_allclose(table_to_pixel(p, intr, T), [u, v], atol=0.01)
