"""Hand-eye solving with every OpenCV method, residuals, and outlier rejection.

Two set-ups:
- eye-to-hand (default): the camera is fixed above the table, the board is
  held by the tool. Unknown X = T_base_camera, and Y = T_tcp_board.
- eye-in-hand: the camera rides on the tool, the board lies still.
  Unknown X = T_tcp_camera, and Y = T_base_board.
In both, every pose i gives the board in the base frame two ways: through
the camera (using X and the detected board) and through the robot (using
the reported TCP pose and Y). Their disagreement is the residual of pose i.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.errors import CalibrationError

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
MODES = ("eye_to_hand", "eye_in_hand")
MIN_POSES = 5


@dataclass(frozen=True)
class PoseResidual:
    translation_mm: float
    rotation_deg: float


@dataclass
class HandEyeSolution:
    method: str
    mode: str
    X: np.ndarray  # T_base_camera (eye-to-hand) or T_tcp_camera (eye-in-hand)
    Y: np.ndarray  # T_tcp_board (eye-to-hand) or T_base_board (eye-in-hand)
    residuals: list[PoseResidual]

    @property
    def rms_translation_mm(self) -> float:
        return float(np.sqrt(np.mean([r.translation_mm**2 for r in self.residuals])))

    @property
    def rms_rotation_deg(self) -> float:
        return float(np.sqrt(np.mean([r.rotation_deg**2 for r in self.residuals])))


@dataclass
class HandEyeResult:
    best: HandEyeSolution
    all_methods: list[HandEyeSolution]
    used_poses: list[int]  # indices into the poses given
    dropped_poses: list[int] = field(default_factory=list)


def _rt(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, :3].copy(), T[:3, 3].reshape(3, 1).copy()


def _T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """Chordal mean: the rotation nearest the summed rotation matrices."""
    U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in poses))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return _T(R, np.mean([T[:3, 3] for T in poses], axis=0))


def rotation_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def board_in_base(mode: str, X: np.ndarray, Y: np.ndarray, T_base_tcp: np.ndarray,
                  T_camera_board: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The board pose in the base frame through the camera and through the robot."""
    if mode == "eye_to_hand":
        return X @ T_camera_board, T_base_tcp @ Y
    return T_base_tcp @ X @ T_camera_board, Y


def _constant_part(mode: str, X: np.ndarray, tcp: list[np.ndarray], cam: list[np.ndarray]) -> np.ndarray:
    """Y given X: the mean over poses of what each pose says it is."""
    if mode == "eye_to_hand":
        return mean_pose([np.linalg.inv(A) @ X @ B for A, B in zip(tcp, cam)])
    return mean_pose([A @ X @ B for A, B in zip(tcp, cam)])


def residuals(mode: str, X: np.ndarray, Y: np.ndarray, tcp: list[np.ndarray], cam: list[np.ndarray],
              board_centre_m: np.ndarray) -> list[PoseResidual]:
    out = []
    centre = np.append(board_centre_m, 1.0)
    for A, B in zip(tcp, cam):
        via_camera, via_robot = board_in_base(mode, X, Y, A, B)
        dt = np.linalg.norm((via_camera @ centre)[:3] - (via_robot @ centre)[:3])
        dr = rotation_angle_deg(via_camera[:3, :3].T @ via_robot[:3, :3])
        out.append(PoseResidual(float(dt * 1000.0), dr))
    return out


def _solve_one(name: str, mode: str, tcp: list[np.ndarray], cam: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    if name in HAND_EYE_METHODS:
        # Eye-to-hand is eye-in-hand with the robot poses inverted: the
        # "camera-to-gripper" answer is then the camera in the base frame.
        robot = tcp if mode == "eye_in_hand" else [np.linalg.inv(T) for T in tcp]
        R_a, t_a = zip(*(_rt(T) for T in robot))
        R_b, t_b = zip(*(_rt(T) for T in cam))
        R, t = cv2.calibrateHandEye(list(R_a), list(t_a), list(R_b), list(t_b), method=HAND_EYE_METHODS[name])
        X = _T(R, t)
        return X, _constant_part(mode, X, tcp, cam)
    # Robot-world-hand-eye solves camera <- world = (camera <- gripper)(gripper <- base)(base <- world),
    # with "world" the still board and "gripper" whatever moves it relative to the camera.
    if mode == "eye_to_hand":
        # camera <- board = (camera <- base)(base <- tcp)(tcp <- board)
        B = tcp
    else:
        # camera <- board = (camera <- tcp)(tcp <- base)(base <- board)
        B = [np.linalg.inv(T) for T in tcp]
    R_w, t_w = zip(*(_rt(T) for T in cam))
    R_g, t_g = zip(*(_rt(T) for T in B))
    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(list(R_w), list(t_w), list(R_g), list(t_g),
                                                            method=ROBOT_WORLD_METHODS[name])
    # OpenCV returns (world <- base) and (gripper <- camera), the inverses of
    # (tcp <- board) and (camera <- base) in the naming used here.
    return np.linalg.inv(_T(R_gc, t_gc)), np.linalg.inv(_T(R_bw, t_bw))


def solve_all(mode: str, tcp: list[np.ndarray], cam: list[np.ndarray], board_centre_m: np.ndarray) -> list[HandEyeSolution]:
    solutions = []
    for name in (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS):
        try:
            X, Y = _solve_one(name, mode, tcp, cam)
        except cv2.error:
            continue  # a method can fail on degenerate input; the others still answer
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            continue
        solutions.append(HandEyeSolution(name, mode, X, Y, residuals(mode, X, Y, tcp, cam, board_centre_m)))
    return solutions


def _score(solution: HandEyeSolution) -> float:
    # 1 degree weighs like 1 mm: at the ~1 m the camera looks over, 1 degree is 17 mm.
    return solution.rms_translation_mm + solution.rms_rotation_deg


def calibrate(
    mode: str,
    T_base_tcp: list[np.ndarray],
    T_camera_board: list[np.ndarray],
    board_centre_m: np.ndarray,
    outlier_factor: float = 3.0,
    outlier_floor_mm: float = 2.0,
    outlier_floor_deg: float = 0.3,
) -> HandEyeResult:
    """Solve with every method, keep the best, drop outlier poses and solve again."""
    if mode not in MODES:
        raise CalibrationError(f"unknown hand-eye mode {mode!r}; use one of {', '.join(MODES)}")
    if len(T_base_tcp) != len(T_camera_board):
        raise CalibrationError("each robot pose needs one board detection")
    if len(T_base_tcp) < MIN_POSES:
        raise CalibrationError(f"{len(T_base_tcp)} poses kept; hand-eye calibration needs at least {MIN_POSES}")
    used = list(range(len(T_base_tcp)))
    dropped: list[int] = []
    while True:
        tcp = [T_base_tcp[i] for i in used]
        cam = [T_camera_board[i] for i in used]
        solutions = solve_all(mode, tcp, cam, board_centre_m)
        if not solutions:
            raise CalibrationError("no hand-eye method found a solution: the poses need more varied tool rotations")
        best = min(solutions, key=_score)
        t = np.array([r.translation_mm for r in best.residuals])
        r = np.array([r.rotation_deg for r in best.residuals])
        limit_t = max(outlier_factor * float(np.median(t)), outlier_floor_mm)
        limit_r = max(outlier_factor * float(np.median(r)), outlier_floor_deg)
        bad = [k for k in range(len(used)) if t[k] > limit_t or r[k] > limit_r]
        if not bad or len(used) - 1 < MIN_POSES:
            return HandEyeResult(best, sorted(solutions, key=_score), used, dropped)
        # Drop the single worst pose and solve again: one bad pose can make others look bad.
        worst = max(bad, key=lambda k: t[k] / limit_t + r[k] / limit_r)
        dropped.append(used.pop(worst))
