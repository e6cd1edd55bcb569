"""Find a ChArUco board in an image and its pose in the camera frame."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.board import BoardSpec
from drivers.errors import CalibrationError
from drivers.types import CameraIntrinsics


@dataclass(frozen=True)
class BoardDetection:
    corners_px: np.ndarray  # (N, 2) ChArUco corners found
    ids: np.ndarray  # (N,) their ids
    T_camera_board: np.ndarray  # 4x4, board frame: origin at a corner, z out of the board
    reprojection_px: float  # RMS reprojection error of the PnP solution
    markers_found: int


def _camera_matrix(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    return intrinsics.matrix.astype(np.float64), np.asarray(intrinsics.distortion, dtype=np.float64)


def detect_board(
    rgb: np.ndarray, spec: BoardSpec, intrinsics: CameraIntrinsics, min_corners: int = 8
) -> BoardDetection:
    """Detect the board and solve its pose; CalibrationError says why a view is unusable."""
    board = spec.cv_board()
    detector = cv2.aruco.CharucoDetector(board)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    corners, ids, marker_corners, _ = detector.detectBoard(gray)
    markers = 0 if marker_corners is None else len(marker_corners)
    found = 0 if ids is None else len(ids)
    if found < min_corners:
        raise CalibrationError(
            f"only {found} of {spec.n_corners} board corners seen ({markers} markers), at least {min_corners} "
            "needed: bring the whole board into view, closer, less tilted, and out of glare"
        )
    object_points, image_points = board.matchImagePoints(corners, ids)
    object_points = object_points.reshape(-1, 3).astype(np.float64)
    image_points = image_points.reshape(-1, 2).astype(np.float64)
    if _collinear(object_points):
        raise CalibrationError("the board corners seen lie on one line; a pose needs corners across the board")
    K, dist = _camera_matrix(intrinsics)
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("the board pose could not be solved from the corners seen; retake the view")
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, K, dist, rvec, tvec)
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - image_points) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return BoardDetection(corners.reshape(-1, 2), ids.ravel(), T, rms, markers)


def _collinear(points: np.ndarray) -> bool:
    centred = points[:, :2] - points[:, :2].mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    return len(singular) < 2 or singular[1] < 1e-6


def draw_detection(rgb: np.ndarray, detection: BoardDetection | None, spec: BoardSpec, intrinsics: CameraIntrinsics,
                   message: str = "") -> np.ndarray:
    """The view with the corners found and the board axes drawn on it (RGB)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if detection is not None:
        cv2.aruco.drawDetectedCornersCharuco(bgr, detection.corners_px.reshape(-1, 1, 2).astype(np.float32),
                                             detection.ids.reshape(-1, 1), (0, 255, 0))
        K, dist = _camera_matrix(intrinsics)
        rvec = cv2.Rodrigues(detection.T_camera_board[:3, :3])[0]
        cv2.drawFrameAxes(bgr, K, dist, rvec, detection.T_camera_board[:3, 3], spec.square_mm / 1000.0 * 2)
    if message:
        cv2.putText(bgr, message, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2, cv2.LINE_AA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
