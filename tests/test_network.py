import numpy as np
import pytest
import torch

from drivers.errors import PolicyError
from drivers.types import Frame
from policies.action_field import ActionFieldPolicy
from policies.base import Policy
from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.network import ActionFieldNet, NetworkConfig, fold_batch_norm, load_backbone_weights


def torchvision_resnet18_encoder_keys() -> set[str]:
    """The state-dict keys torchvision's resnet18 has, minus its fc layer."""
    bn = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    keys = {"conv1.weight", *(f"bn1.{k}" for k in bn)}
    for layer in range(1, 5):
        for block in range(2):
            p = f"layer{layer}.{block}"
            keys |= {f"{p}.conv1.weight", f"{p}.conv2.weight"}
            keys |= {f"{p}.bn1.{k}" for k in bn} | {f"{p}.bn2.{k}" for k in bn}
            if layer > 1 and block == 0:
                keys |= {f"{p}.downsample.0.weight"} | {f"{p}.downsample.1.{k}" for k in bn}
    return keys


def test_encoder_uses_torchvision_resnet18_names():
    assert set(ActionFieldNet().encoder.state_dict()) == torchvision_resnet18_encoder_keys()


def test_backbone_weights_load_from_a_torchvision_style_file(tmp_path):
    donor = ActionFieldNet()
    state = {k: torch.randn_like(v.float()) if v.is_floating_point() else v for k, v in donor.encoder.state_dict().items()}
    state["fc.weight"] = torch.zeros(1000, 512)  # torchvision files carry the classifier too
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    net = ActionFieldNet()
    used = load_backbone_weights(net, path)
    assert "fc.weight" not in used and len(used) == len(torchvision_resnet18_encoder_keys())
    assert torch.equal(net.encoder.layer3[1].conv2.weight, state["layer3.1.conv2.weight"])
    torch.save({"something": torch.zeros(3)}, tmp_path / "other.pth")
    with pytest.raises(PolicyError, match="no resnet18"):
        load_backbone_weights(net, tmp_path / "other.pth")


def test_outputs_have_the_input_resolution_and_the_heads_ranges():
    cfg = NetworkConfig(width=64, height=48)
    net = ActionFieldNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.randint(0, 256, (2, 3, 48, 64)))
    for key in ("score", "sin", "cos", "distance_px"):
        assert out[key].shape == (2, 48, 64)
    assert out["sin"].abs().max() <= 1 and out["cos"].abs().max() <= 1
    d_b = 10.0 * 64 / 128
    assert cfg.d_base_px == d_b
    assert out["distance_px"].min() >= 0.25 * d_b and out["distance_px"].max() <= 3.0 * d_b


def test_checkpoint_round_trip_in_fp16_and_bad_files(tmp_path):
    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, net, {"note": "test"}, half=True)
    loaded, payload = load_checkpoint(path)
    assert payload["extra"]["note"] == "test"
    x = torch.randint(0, 256, (1, 3, 48, 64))
    with torch.no_grad():
        a, b = net(x)["score"], loaded(x)["score"]
    assert torch.allclose(a, b, atol=0.05)
    with pytest.raises(PolicyError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(PolicyError, match="truncated"):
        load_checkpoint(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": 1}, foreign)
    with pytest.raises(PolicyError, match="not a robot-app"):
        load_checkpoint(foreign)
    mismatched = tmp_path / "mismatched.pt"
    payload = torch.load(path, weights_only=False)
    payload["network"]["score_channels"] = [8, 8, 8]
    torch.save(payload, mismatched)
    with pytest.raises(PolicyError, match="does not match"):
        load_checkpoint(mismatched)


def test_action_field_policy_picks_the_best_garment_pixel():
    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    policy = ActionFieldPolicy(net)
    assert isinstance(policy, Policy)
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    frame = Frame(rgb, np.ones((96, 128), np.float32), __import__("drivers").CameraIntrinsics(128, 96, 100, 100, 63.5, 47.5), 0.0)
    decision = policy.act(frame, mask, k=5)
    assert len(decision.candidates) == 5
    for a in decision.candidates:
        assert mask[int(round(a.y_px)), int(round(a.x_px))]
    scores = [a.score for a in decision.candidates]
    assert scores == sorted(scores, reverse=True)
    # The chosen one is the highest score of the network inside the (eroded) mask.
    maps = policy.maps(rgb)
    best = decision.action
    assert np.isclose(best.score, maps["score"][int(best.y_px // 2), int(best.x_px // 2)])
    assert decision.field.score.shape == mask.shape


def test_the_policy_folds_batch_norms_into_its_own_copy_and_computes_the_same_maps():
    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    gen = torch.Generator().manual_seed(0)
    for bn in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)):  # statistics of a trained net
        bn.running_mean.copy_(torch.randn(bn.num_features, generator=gen) * 0.5)
        bn.running_var.copy_(torch.rand(bn.num_features, generator=gen) + 0.5)
        bn.weight.data.copy_(torch.rand(bn.num_features, generator=gen) + 0.5)
        bn.bias.data.copy_(torch.randn(bn.num_features, generator=gen) * 0.1)
    policy = ActionFieldPolicy(net, mirror_average=False)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in policy.net.modules())
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()) == 25  # the caller's network is untouched
    rgb = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    with torch.inference_mode():
        plain = net(torch.from_numpy(rgb).permute(2, 0, 1)[None])
    for key, value in policy.maps(rgb).items():
        np.testing.assert_allclose(value, plain[key][0].numpy(), atol=1e-4, rtol=1e-4)
    with pytest.raises(PolicyError, match="eval mode"):
        fold_batch_norm(ActionFieldNet(NetworkConfig(width=64, height=48)).train())


def test_the_shipped_checkpoint_is_a_trained_fp16_model_that_acts_on_a_simulated_frame(hard_tshirt_snapshots):
    from calibration.plane import TablePlane
    from mock_hardware.drivers import MockCamera
    from policies.action_field import DEFAULT_CHECKPOINT
    from policies.base import tell_table

    assert DEFAULT_CHECKPOINT.stat().st_size < 60e6
    payload = torch.load(DEFAULT_CHECKPOINT, map_location="cpu", weights_only=False)
    assert payload["model"]["encoder.conv1.weight"].dtype == torch.float16 and "optimizer" not in payload
    history = payload["extra"]["history"]
    assert payload["extra"]["data"]["samples"] > 1000 and len(history) == payload["extra"]["epoch"] >= 5
    assert history[-1]["val_total"] < history[0]["val_total"]  # it learned on held-out scenes
    cell, snaps = hard_tshirt_snapshots
    cell.restore(snaps[0])
    with MockCamera(cell) as camera:
        frame, mask = camera.capture(), camera.ground_truth_mask()
    policy = ActionFieldPolicy.from_checkpoint()
    tell_table(policy, cell.camera.T_world_camera(), TablePlane())  # for a model that reads the cloth's height
    decision = policy.act(frame, mask, k=5)
    assert len(decision.candidates) == 5
    assert all(mask[int(round(a.y_px)), int(round(a.x_px))] for a in decision.candidates)


def _mirrored(maps: dict[str, np.ndarray], lr: bool, tb: bool) -> dict[str, np.ndarray]:
    """Maps as a perfectly mirror-consistent network would give for the mirrored image."""
    out = {}
    for k, v in maps.items():
        if lr:
            v = v[..., ::-1] * (-1.0 if k == "cos" else 1.0)
        if tb:
            v = v[..., ::-1, :] * (-1.0 if k == "sin" else 1.0)
        out[k] = np.ascontiguousarray(v)
    return out


def test_mirror_mean_keeps_a_consistent_field_and_cancels_a_lean():
    from policies.action_field import mirror_mean

    rng = np.random.default_rng(0)
    base = {k: rng.normal(size=(6, 8)).astype(np.float32) for k in ("score", "sin", "cos", "distance_px")}
    views = [_mirrored(base, lr, tb) for lr, tb in ((False, False), (True, False), (False, True), (True, True))]
    stacked = {k: np.stack([v[k] for v in views]) for k in base}
    for k, v in mirror_mean(stacked).items():
        assert np.allclose(v, base[k], atol=1e-6), k
    # A field leaning one way whatever the image (here down-right everywhere) averages out.
    lean = {"sin": np.full((4, 6, 8), 0.6, np.float32), "cos": np.full((4, 6, 8), 0.8, np.float32)}
    out = mirror_mean(lean)
    assert np.allclose(out["sin"], 0.0) and np.allclose(out["cos"], 0.0)


def test_the_mirror_averaged_policy_is_exactly_mirror_consistent():
    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    rgb = np.random.default_rng(1).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    averaged = ActionFieldPolicy(net, mirror_average=True)
    single = ActionFieldPolicy(net, mirror_average=False)
    assert averaged.name == "action_field" and single.name == "action_field_single"
    for lr, tb in ((True, False), (False, True)):
        image = rgb[:, ::-1] if lr else rgb
        image = image[::-1] if tb else image
        expected = _mirrored(averaged.maps(rgb), lr, tb)
        got = averaged.maps(np.ascontiguousarray(image))
        for k in expected:
            assert np.allclose(got[k], expected[k], atol=1e-4), (k, lr, tb)
    # The plain pass of an untrained network is not: that is what the average is for.
    plain = _mirrored(single.maps(rgb), True, False)
    assert not np.allclose(single.maps(np.ascontiguousarray(rgb[:, ::-1]))["cos"], plain["cos"], atol=1e-3)


def test_the_in_graph_mirror_average_is_the_numpy_one():
    import torch

    from policies.action_field import MirrorAveraged, mirror_mean

    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    x = np.random.default_rng(2).integers(0, 255, (48, 64, 3), dtype=np.uint8).transpose(2, 0, 1)
    stack = np.ascontiguousarray(np.stack([x, x[:, :, ::-1], x[:, ::-1, :], x[:, ::-1, ::-1]]))
    with torch.inference_mode():
        expected = mirror_mean({k: v.numpy() for k, v in net(torch.from_numpy(stack)).items()})
        got = MirrorAveraged(net)(torch.from_numpy(np.ascontiguousarray(x[None])))
    for key, value in expected.items():
        assert got[key].shape == (1, *value.shape)
        assert np.allclose(got[key][0].numpy(), value, atol=1e-5), key


def test_a_pull_length_scale_lengthens_every_pull_within_the_heads_range_and_is_checked():
    from drivers import CameraIntrinsics
    from policies.heuristic import HeuristicPolicy
    from policies.registry import make_policy

    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    frame = Frame(rgb, np.ones((96, 128), np.float32), CameraIntrinsics(128, 96, 100, 100, 63.5, 47.5), 0.0)
    plain = ActionFieldPolicy(net).act(frame, mask, k=5).candidates
    longer = ActionFieldPolicy(net, length_scale=1.4).act(frame, mask, k=5).candidates
    hi = ActionFieldPolicy(net).spec.d_range_px[1] * 2  # the frame is twice the network's width
    for a, b in zip(plain, longer):
        assert (a.x_px, a.y_px, a.theta_rad) == (b.x_px, b.y_px, b.theta_rad)  # the same pulls, only longer
        assert b.distance_px == pytest.approx(min(a.distance_px * 1.4, hi), rel=1e-4)
    h_plain = HeuristicPolicy().act(frame, mask, k=3).candidates
    h_longer = HeuristicPolicy(length_scale=1.4).act(frame, mask, k=3).candidates
    assert [b.distance_px for b in h_longer] == pytest.approx([1.4 * a.distance_px for a in h_plain])
    with pytest.raises(PolicyError, match="outside 0.25-4"):
        ActionFieldPolicy(net, length_scale=0.0)
    from drivers.errors import ConfigError

    with pytest.raises(ConfigError, match="not to random"):
        make_policy("random", length_scale=1.4)
    with pytest.raises(ConfigError, match="align"):
        make_policy("heuristic", length_scale=1.4, task="align")


def test_a_blurred_score_picks_the_centre_of_a_high_region_over_a_lone_peak_and_ignores_the_table():
    from drivers import CameraIntrinsics
    from policies.action_field import blurred_within, check_score_blur

    score = np.zeros((48, 64), np.float32)
    mask = np.zeros((48, 64), bool)
    mask[10:40, 10:50] = True
    score[20:29, 30:39] = 0.8  # a region that scores high
    score[15, 15] = 1.0  # one pixel's peak, higher
    score[~mask] = 5.0  # the table's scores must not leak in
    assert np.unravel_index(np.argmax(np.where(mask, score, -np.inf)), score.shape) == (15, 15)
    blurred = blurred_within(score, mask, 2.0)
    assert np.unravel_index(np.argmax(np.where(mask, blurred, -np.inf)), score.shape) == (24, 34)
    assert blurred[mask].max() <= 1.0 and np.array_equal(blurred[~mask], score[~mask])
    flat = np.where(mask, 0.3, 5.0).astype(np.float32)  # a uniform map stays uniform up to the mask's edge
    assert np.allclose(blurred_within(flat, mask, 2.0)[mask], 0.3, atol=1e-5)
    torch.manual_seed(0)
    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    frame = Frame(rgb, np.ones((96, 128), np.float32), CameraIntrinsics(128, 96, 100, 100, 63.5, 47.5), 0.0)
    big = np.zeros((96, 128), bool)
    big[20:80, 20:100] = True
    plain, blurred_policy = ActionFieldPolicy(net), ActionFieldPolicy(net, score_blur_px=3.0)
    a, b = plain.act(frame, big).action, blurred_policy.act(frame, big).action
    assert (a.x_px, a.y_px) != (b.x_px, b.y_px)  # a random network's map is rough: the blur moves its pick
    with pytest.raises(PolicyError, match="outside 0-8"):
        check_score_blur(-1.0)


def _perturbed(net: ActionFieldNet, seed: int = 0) -> ActionFieldNet:
    """``net`` with every weight nudged, so that a channel whose weights start at zero starts to count."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen))
    return net.eval()


def test_a_height_channel_starts_as_the_same_function_of_the_image_and_then_counts():
    from policies.network import height_channel, with_height_input, with_target_input

    net = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    widened = with_height_input(net).eval()
    assert widened.config.in_channels == 4 and widened.config.height_input
    rgb = torch.randint(0, 256, (2, 3, 48, 64), dtype=torch.uint8)
    high = torch.cat([rgb, torch.full((2, 1, 48, 64), 200, dtype=torch.uint8)], dim=1)
    low = torch.cat([rgb, torch.zeros((2, 1, 48, 64), dtype=torch.uint8)], dim=1)
    with torch.no_grad():
        plain, on_high, on_low = net(rgb), widened(high), widened(low)
        for key in plain:
            assert torch.allclose(plain[key], on_high[key], atol=1e-5), key
        trained = _perturbed(widened)
        assert not torch.allclose(trained(high)["score"], trained(low)["score"])
    # Half-millimetre steps, saturating: 1 cm reads 20, 20 cm the top of the scale, below the table 0.
    assert height_channel(np.array([0.01, 0.2, -0.003])).tolist() == [20, 255, 0]
    # Height then target: a conditioned model cannot gain a height channel before its target one.
    both = with_target_input(widened)
    assert both.config.in_channels == 5
    with pytest.raises(Exception, match="target-conditioned model cannot gain a height channel"):
        with_height_input(with_target_input(net))


def test_a_policy_that_reads_height_measures_it_from_the_table_it_is_told():
    from calibration.plane import TablePlane
    from drivers.types import CameraIntrinsics
    from policies.network import with_height_input

    net = _perturbed(with_height_input(ActionFieldNet(NetworkConfig(width=64, height=48))))
    policy = ActionFieldPolicy(net, mirror_average=False)
    intr = CameraIntrinsics(128, 96, 100, 100, 63.5, 47.5)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from 1 m
    T[2, 3] = 1.0
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    depth = np.ones((96, 128), np.float32)
    depth[mask] = 0.97  # a 3 cm pile
    frame = Frame(rgb, depth, intr, 0.0)
    with pytest.raises(PolicyError, match="tell it the table"):
        policy.act(frame, mask)
    policy.set_table(T, TablePlane())
    assert policy.height_of(frame)[25, 32] == pytest.approx(0.03, abs=1e-4)
    assert np.abs(policy.height_of(frame)[:10]).max() < 1e-4
    piled = policy.act(frame, mask).field.score
    flat = policy.act(Frame(rgb, np.ones_like(depth), intr, 0.0), mask).field.score
    assert not np.allclose(piled, flat)  # the network reads the pile
    # The same height map given by hand is what the policy computed from the depth image.
    by_hand = policy.maps(rgb, np.where(mask, 0.03, 0.0).astype(np.float32))["score"]
    assert np.allclose(policy.maps(rgb, policy.height_of(frame))["score"], by_hand, atol=1e-4)


def test_the_backends_bench_compares_a_height_model_on_the_heights_it_is_given():
    from bench.policy import decision_agreement, network_input_of
    from calibration.plane import TablePlane
    from drivers.types import CameraIntrinsics
    from policies.network import height_channel, with_height_input

    net = _perturbed(with_height_input(ActionFieldNet(NetworkConfig(width=64, height=48))))
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (6, 48, 64, 3), dtype=np.uint8)
    mask = np.zeros((6, 48, 64), bool)
    mask[:, 10:40, 15:50] = True
    heights = np.where(mask, rng.uniform(0, 0.04, mask.shape), 0.0).astype(np.float32)
    same = decision_agreement(ActionFieldPolicy(net), ActionFieldPolicy(net), rgb, mask, heights_m=heights)
    assert same.images == 6 and same.same_pixel == 1.0
    # The heights reach the network: the bench's input carries them as the fourth channel.
    policy = ActionFieldPolicy(net)
    frame = Frame(rgb[0], (1.0 - heights[0]).astype(np.float32), CameraIntrinsics(64, 48, 64.0, 64.0, 32, 24), 0.0)
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[2, 3] = 1.0
    policy.set_table(T, TablePlane())
    x = network_input_of(policy, frame)
    assert x.shape == (1, 4, 48, 64) and np.array_equal(x[0, 3], height_channel(heights[0]))


def test_a_model_without_its_height_channel_computes_what_it_gives_a_flat_cloth():
    from policies.network import with_height_input, without_height_input

    net = _perturbed(with_height_input(ActionFieldNet(NetworkConfig(width=64, height=48)))).eval()
    colour = without_height_input(net).eval()
    assert not colour.config.height_input and colour.config.in_channels == 3
    rgb = torch.from_numpy(np.random.default_rng(2).integers(0, 255, (2, 3, 48, 64), dtype=np.uint8))
    flat = torch.cat([rgb, torch.zeros((2, 1, 48, 64), dtype=torch.uint8)], dim=1)
    with torch.no_grad():
        want, got = net(flat), colour(rgb)
        piled = net(torch.cat([rgb, torch.full((2, 1, 48, 64), 40, dtype=torch.uint8)], dim=1))
    for key in want:
        torch.testing.assert_close(got[key], want[key], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(piled["score"], want["score"])  # the dropped channel was read
