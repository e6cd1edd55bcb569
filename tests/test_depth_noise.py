import numpy as np
import pytest

from drivers.errors import ConfigError

from mock_hardware.cell import SimCell
from mock_hardware.depth_noise import DepthNoise
from mock_hardware.drivers import MockCamera
from mock_hardware.garments import catalogue_outline
from trials.segmentation import Background, segment


def test_noise_has_its_rms_at_the_reference_distance_grows_with_its_square_and_repeats():
    noise = DepthNoise(0.003, reference_distance_m=1.25)
    depth = np.full((480, 640), 1.25, np.float32)
    depth[:, 320:] = 2.5  # twice as far: four times the error
    depth[:10] = 0.0  # no depth stays no depth
    noisy = noise.apply(depth, frame_number=1)
    error = noisy - depth
    assert np.all(noisy[:10] == 0)
    assert np.sqrt(np.mean(error[10:, :320] ** 2)) == pytest.approx(0.003, rel=0.1)
    assert np.sqrt(np.mean(error[10:, 320:] ** 2)) == pytest.approx(0.012, rel=0.1)
    assert abs(error[10:].mean()) < 0.001  # no bias
    assert np.array_equal(noisy, noise.apply(depth, frame_number=1))
    assert not np.array_equal(noisy, noise.apply(depth, frame_number=2))
    # Neighbours err together (the stereo matcher's window), pixels far apart do not.
    flat = error[10:, :320]
    assert np.corrcoef(flat[:, :-1].ravel(), flat[:, 1:].ravel())[0, 1] > 0.8
    assert abs(np.corrcoef(flat[:, :-40].ravel(), flat[:, 40:].ravel())[0, 1]) < 0.2
    assert noise.apply(depth, 1).dtype == np.float32
    assert DepthNoise(0.0).apply(depth, 1) is depth


def test_a_negative_noise_is_refused():
    with pytest.raises(ValueError, match="0 or more"):
        DepthNoise(-0.001)


def test_the_noisy_camera_errs_each_capture_and_a_background_of_many_captures_keeps_their_spread(tmp_path):
    cell = SimCell(catalogue_outline("towel"))
    with MockCamera(cell) as exact, MockCamera(cell, depth_noise=DepthNoise(0.003)) as noisy:
        truth, background_truth = exact.capture().depth_m, exact.capture_background().depth_m
        first, second = noisy.capture().depth_m, noisy.capture().depth_m
        background = Background.from_frames([noisy.capture_background() for _ in range(15)])
        mask = exact.ground_truth_mask()
        shot = noisy.capture()
    rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)))  # noqa: E731
    assert rms(first, truth) == pytest.approx(0.003, rel=0.15)
    assert rms(second, truth) == pytest.approx(0.003, rel=0.15) and not np.array_equal(first, second)
    # The median of 15 captures, as `robot-app camera background` takes on the real camera, and their spread.
    assert rms(background.depth_m, background_truth) < 0.5 * 0.003
    assert float(np.median(background.depth_spread_m)) == pytest.approx(0.003, rel=0.15)
    background.save(tmp_path / "bg.npz")
    assert np.array_equal(Background.load(tmp_path / "bg.npz").depth_spread_m, background.depth_spread_m)
    # With the spread, the height cue asks for 3.5 of them: the towel is found and the table's noise is not.
    found = segment(shot, background).mask
    assert (found & mask).sum() / (found | mask).sum() > 0.95
    blind = segment(shot, Background(background.rgb, background.depth_m)).mask  # the fixed 4 mm threshold
    assert (blind & ~mask).sum() > 10 * max((found & ~mask).sum(), 1)


def test_an_old_background_file_without_a_spread_still_loads(tmp_path):
    rgb, depth = np.zeros((4, 6, 3), np.uint8), np.ones((4, 6), np.float32)
    np.savez_compressed(tmp_path / "old.npz", rgb=rgb, depth_m=depth)
    old = Background.load(tmp_path / "old.npz")
    assert old.depth_spread_m is None and np.array_equal(old.depth_m, depth)
    np.savez_compressed(tmp_path / "bad.npz", rgb=rgb, depth_m=depth, depth_spread_m=np.zeros((2, 2), np.float32))
    with pytest.raises(ConfigError, match="unreadable .*depth spread is \\(2, 2\\)"):
        Background.load(tmp_path / "bad.npz")
