"""The policies' runtimes: OpenVINO must choose what torch chooses, and its cache must follow the weights."""

import shutil

import numpy as np
import pytest
import torch

from calibration.plane import TablePlane
from drivers.errors import ConfigError
from mock_hardware.drivers import MockCamera
from mock_hardware.scene import SimCameraConfig
from policies import inference
from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
from policies.base import tell_table
from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.inference import make_runner, resolve_backend
from policies.network import ActionFieldNet, NetworkConfig
from policies.spatial_action_map import SpatialActionMapNet, SpatialActionMapPolicy, StackConfig
from robot_app.sim_setup import make_sim_cell

pytest.importorskip("openvino")


@pytest.fixture(scope="module")
def crumpled_frames():
    frames = []
    for seed in (1_000_001, 1_000_002, 1_000_003):
        with MockCamera(make_sim_cell("long_sleeve", None, "hard", seed)) as camera:
            frames.append((camera.capture(), camera.ground_truth_mask()))
    return frames


def test_openvino_f32_gives_torch_maps_and_bf16_chooses_within_a_pixel_or_two(crumpled_frames):
    torch.set_num_threads(1)
    reference = ActionFieldPolicy.from_checkpoint(DEFAULT_CHECKPOINT, threads=1, backend="torch")
    f32 = ActionFieldPolicy.from_checkpoint(DEFAULT_CHECKPOINT, threads=1, backend="openvino", precision="f32")
    bf16 = ActionFieldPolicy.from_checkpoint(DEFAULT_CHECKPOINT, threads=1, backend="openvino", precision="bf16")
    assert f32.backend == "openvino" and reference.backend == "torch"
    for policy in (reference, f32, bf16):  # the table, for a model that reads the cloth's height
        tell_table(policy, SimCameraConfig().T_world_camera(), TablePlane())
    for frame, mask in crumpled_frames:
        height = reference.height_of(frame)
        want, got = reference.maps(frame.rgb, height), f32.maps(frame.rgb, height)
        assert set(got) == set(want)
        for key in want:
            np.testing.assert_allclose(got[key], want[key], atol=2e-4)
        a = reference.act(frame, mask).action
        c = f32.act(frame, mask).action
        assert (c.x_px, c.y_px, c.theta_rad, c.distance_px) == pytest.approx((a.x_px, a.y_px, a.theta_rad, a.distance_px), abs=1e-3)
        # bf16 moves the scores by ~1e-3: the chosen start may move to a neighbour of similar score.
        b = bf16.act(frame, mask).action
        assert np.hypot(a.x_px - b.x_px, a.y_px - b.y_px) <= 2 * 5 * np.sqrt(2)  # two policy pixels
        assert np.max(np.abs(bf16.maps(frame.rgb, height)["score"] - want["score"])) < 0.05


def test_the_spatial_action_map_runs_alike_on_both_runtimes(crumpled_frames):
    torch.manual_seed(0)
    net = SpatialActionMapNet(NetworkConfig()).eval()
    stack = StackConfig(rotations=4, scales=(1.0, 2.0))
    reference = SpatialActionMapPolicy(net, stack, batch=4, backend="torch")
    other = SpatialActionMapPolicy(net, stack, batch=4, backend="openvino", precision="f32")
    frame, mask = crumpled_frames[0]
    a, b = reference.act(frame, mask, k=3), other.act(frame, mask, k=3)
    assert [c.score for c in b.candidates] == pytest.approx([c.score for c in a.candidates], abs=1e-3)
    assert b.action.x_px == pytest.approx(a.action.x_px) and b.action.theta_rad == pytest.approx(a.action.theta_rad)


def test_the_conversion_is_cached_beside_the_checkpoint_and_rebuilt_for_new_weights(tmp_path, monkeypatch):
    weights = tmp_path / "model.pt"
    shutil.copy(DEFAULT_CHECKPOINT, weights)
    net, payload = load_checkpoint(weights)
    x = np.zeros((1, net.config.in_channels, net.config.height, net.config.width), np.uint8)
    make_runner(net, "openvino", weights, 1, "f32")(x)
    cache = tmp_path / "model.pt.openvino"
    first = sorted(p.name for p in cache.glob("*.xml"))
    assert len(first) == 1 and first[0].startswith(inference.file_digest(weights))

    def no_conversion(*args, **kwargs):
        raise AssertionError("converted again although a conversion of these weights is cached")

    import openvino

    with monkeypatch.context() as patch:
        patch.setattr(openvino, "convert_model", no_conversion)
        make_runner(net, "openvino", weights, 1, "f32")(x)  # read from the cache
    # New weights under the same path: a new conversion, and the stale one is gone.
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(1.01)
    save_checkpoint(weights, net, extra=payload.get("extra"))
    out = make_runner(net, "openvino", weights, 1, "f32")(x)
    second = sorted(p.name for p in cache.glob("*.xml"))
    assert len(second) == 1 and second != first
    with torch.inference_mode():
        np.testing.assert_allclose(out["score"], net(torch.from_numpy(x))["score"].numpy(), rtol=1e-4, atol=2e-4)


def test_backend_choices_are_checked(monkeypatch):
    with pytest.raises(ConfigError, match="unknown backend"):
        resolve_backend("tensorrt")
    assert resolve_backend("auto") == "openvino"
    monkeypatch.setattr(inference, "openvino_available", lambda: False)
    assert resolve_backend("auto") == "torch"
    with pytest.raises(ConfigError, match="pip install openvino"):
        resolve_backend("openvino")
    with pytest.raises(ConfigError, match="runs in f32"):
        make_runner(ActionFieldNet(), "torch", precision="bf16")


@pytest.mark.parametrize("separation", [1.0, 3.0, 16.0])
def test_top_k_picks_are_the_greedy_best_pixels_a_separation_apart(separation):
    from policies.base import top_k_in_mask

    rng = np.random.default_rng(int(separation))
    score = rng.random((96, 128)).astype(np.float32)
    mask = np.zeros((96, 128), bool)
    mask[20:70, 30:100] = True
    picks = top_k_in_mask(score, mask, 20, separation)
    assert all(mask[r, c] for r, c in picks)
    if len(picks) < 20:  # only when no garment pixel is left that far from every pick
        assert separation == 16.0
        values_floor = -np.inf
    else:
        values_floor = None
    values = [score[r, c] for r, c in picks]
    assert values == sorted(values, reverse=True)
    for i, (r, c) in enumerate(picks):
        for pr, pc in picks[:i]:
            assert (r - pr) ** 2 + (c - pc) ** 2 >= separation**2
    # Greedy: every garment pixel better than the last pick lies near an earlier pick.
    ys, xs = np.nonzero(mask & (score > (values[-1] if values_floor is None else values_floor)))
    for y, x in zip(ys, xs):
        assert (y, x) in picks or min((y - r) ** 2 + (x - c) ** 2 for r, c in picks) < separation**2
