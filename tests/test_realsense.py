import time
from types import SimpleNamespace

import numpy as np
import pytest

from drivers import realsense
from drivers.errors import CameraError
from drivers.realsense import RealSenseCamera, RealSenseConfig
from mock_hardware.cell import SimCell
from mock_hardware.crumple import crumple
from mock_hardware.drivers import MockCamera
from mock_hardware.garments import catalogue_outline
from mock_hardware.realsense_recording import recorded_image_frames, write_recording


@pytest.fixture(scope="module")
def sim_frames():
    cell = SimCell(catalogue_outline("towel"))
    crumple(cell, "easy", 4)
    with MockCamera(cell) as camera:
        frames = [camera.capture()]
        cell.place_garment(np.array([0.1, 0.05]), 0.3)
        frames.append(camera.capture())
        frames.append(camera.capture())
    return frames


def test_playback_gives_the_recorded_pixels_depth_in_metres_and_intrinsics(tmp_path, sim_frames):
    # A camera counts colour and depth frames separately: their numbers differ in a real recording.
    path = write_recording(tmp_path / "sim.db3", sim_frames, serial="SIM42", depth_number_offset=1000)
    assert recorded_image_frames(path) == [len(sim_frames)] * 2
    with RealSenseCamera(RealSenseConfig(playback_file=path)) as camera:
        assert camera.serial == "SIM42"
        assert camera.depth_scale_m == pytest.approx(0.001)
        got = [camera.capture() for _ in range(len(sim_frames))]
    intr = sim_frames[0].intrinsics
    for frame, original in zip(got, sim_frames):
        assert frame.intrinsics.fx == pytest.approx(intr.fx) and frame.intrinsics.cy == pytest.approx(intr.cy)
        assert np.array_equal(frame.rgb, original.rgb)
        # rs.align leaves a few holes (0 = unknown) where its reprojection rounds away.
        valid = frame.depth_m > 0
        assert valid.mean() > 0.97  # 1.8 % seen: a regular pattern of single-pixel holes
        # z16 holds millimetres; at depth edges align may move a pixel by one.
        error = np.abs(frame.depth_m - original.depth_m)[valid]
        assert np.percentile(error, 99) < 0.0006
    assert [f.frame_number for f in got] == [0, 1, 2]


def test_playback_loses_no_frame_when_the_machine_is_slow_after_starting_it(tmp_path, sim_frames, monkeypatch):
    rs = pytest.importorskip("pyrealsense2")

    class SlowPipeline(rs.pipeline):
        def start(self, *args):
            profile = super().start(*args)
            time.sleep(0.5)  # a loaded machine: in real time the three frames would play out meanwhile
            return profile

    monkeypatch.setattr(realsense, "_rs", lambda: SimpleNamespace(**{**vars(rs), "pipeline": SlowPipeline}))
    path = write_recording(tmp_path / "slow.db3", sim_frames)
    with RealSenseCamera(RealSenseConfig(playback_file=path)) as camera:
        assert [camera.capture().frame_number for _ in sim_frames] == [0, 1, 2]


def test_depth_recorded_at_half_resolution_is_aligned_to_colour(tmp_path, sim_frames):
    path = write_recording(tmp_path / "half.db3", sim_frames[:2], depth_scale=2)
    with RealSenseCamera(RealSenseConfig(playback_file=path)) as camera:
        frame = camera.capture()
    original = sim_frames[0]
    assert frame.depth_m.shape == original.rgb.shape[:2]
    valid = frame.depth_m > 0
    assert valid.mean() > 0.9
    # Away from depth edges, the aligned depth matches the simulator's depth.
    error = np.abs(frame.depth_m - original.depth_m)[valid]
    assert np.median(error) < 0.002


def test_bad_recordings_give_clear_errors(tmp_path, sim_frames):
    with pytest.raises(CameraError, match="does not exist"):
        RealSenseCamera(RealSenseConfig(playback_file=tmp_path / "missing.db3")).connect()
    corrupt = tmp_path / "corrupt.db3"
    corrupt.write_bytes(b"SQLite format 3\x00" + b"\x00" * 200)
    with pytest.raises(CameraError, match="could not be read"):
        RealSenseCamera(RealSenseConfig(playback_file=corrupt)).connect()
    no_depth = write_recording(tmp_path / "nodepth.db3", sim_frames[:1], include_depth=False)
    with pytest.raises(CameraError, match="no depth stream"):
        RealSenseCamera(RealSenseConfig(playback_file=no_depth)).connect()
    wrong = tmp_path / "frames.mp4"
    wrong.write_bytes(b"x")
    with pytest.raises(CameraError, match="not a RealSense recording"):
        RealSenseCamera(RealSenseConfig(playback_file=wrong)).connect()


def test_a_source_that_stops_delivering_frames_times_out_with_an_error(tmp_path, sim_frames):
    path = write_recording(tmp_path / "three.db3", sim_frames)
    # Asks for frames until the recording runs dry: every recorded frame, then the clear error, never a hang.
    captured = 0
    with RealSenseCamera(RealSenseConfig(playback_file=path, timeout_ms=2000)) as camera:
        with pytest.raises(CameraError, match="no frame .* within 2000 ms"):
            for _ in range(len(sim_frames) + 1):
                camera.capture()
                captured += 1
    assert captured == len(sim_frames)
