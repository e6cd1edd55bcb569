import numpy as np
import pytest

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


def test_the_noisy_camera_errs_each_capture_and_its_background_is_a_quieter_median():
    cell = SimCell(catalogue_outline("towel"))
    with MockCamera(cell) as exact, MockCamera(cell, depth_noise=DepthNoise(0.003)) as noisy:
        truth, background_truth = exact.capture().depth_m, exact.capture_background().depth_m
        first, second = noisy.capture().depth_m, noisy.capture().depth_m
        background = noisy.capture_background()
        mask = exact.ground_truth_mask()
    rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)))  # noqa: E731
    assert rms(first, truth) == pytest.approx(0.003, rel=0.15)
    assert rms(second, truth) == pytest.approx(0.003, rel=0.15) and not np.array_equal(first, second)
    # The median of 15 captures, as `robot-app camera background` takes on the real camera.
    assert rms(background.depth_m, background_truth) < 0.5 * 0.003
    # A flat towel is still found at this noise (its colour differs from the table's).
    found = segment(noisy.capture(), Background.from_frame(background)).mask
    assert (found & mask).sum() / (found | mask).sum() > 0.9
