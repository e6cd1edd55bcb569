"""The spatial-action-map baseline: its image stack, its choice, its loss."""

import math

import numpy as np
import pytest
import torch

from drivers.types import CameraIntrinsics, Frame, PullAction
from policies.network import NetworkConfig
from policies.spatial_action_map import (
    SpatialActionMapNet,
    SpatialActionMapPolicy,
    StackConfig,
    copy_to_image_px,
    image_to_copy_px,
    spatial_action_map_loss,
    stack_grid,
    transform_stack,
)

W, H = 128, 96


def test_presets_match_the_peers():
    assert StackConfig.cloth_funnels().size == 16 * 5
    flingbot = StackConfig.flingbot()
    assert flingbot.size == 12 * 8 and flingbot.scales[0] == 1.0 and flingbot.scales[-1] == pytest.approx(2.75)


@pytest.mark.parametrize("zoom_out", [True, False])
def test_a_pixel_lands_where_the_copy_transform_says_and_copy_x_is_the_pull_direction(zoom_out):
    config = StackConfig(rotations=8, scales=(1.0, 2.0), zoom_out=zoom_out)
    image = torch.zeros(1, 1, H, W)
    x, y = 70, 52
    image[0, 0, y, x] = 1.0
    pairs = [(r, s) for r in range(8) for s in range(2)]
    copies = transform_stack(image.expand(len(pairs), -1, -1, -1), stack_grid(config, W, H, pairs))
    for i, (r, s) in enumerate(pairs):
        angle, span = float(config.angles_rad[r]), config.span(s)
        u, v = image_to_copy_px(x, y, angle, span, W, H)
        row, col = divmod(int(torch.argmax(copies[i, 0])), W)
        assert abs(col - u) <= 1.0 and abs(row - v) <= 1.0, (r, s)
        assert copy_to_image_px(u, v, angle, span, W, H) == pytest.approx((x, y))
    # A step of d along the copy's +x is a step of d * scale (zoomed out; d / scale magnified) along `angle`.
    angle = float(config.angles_rad[3])
    u, v = image_to_copy_px(x, y, angle, config.span(1), W, H)
    x2, y2 = copy_to_image_px(u + 10, v, angle, config.span(1), W, H)
    assert math.atan2(y2 - y, x2 - x) == pytest.approx(math.atan2(math.sin(angle), math.cos(angle)))
    assert math.hypot(x2 - x, y2 - y) == pytest.approx(10 * 2.0 if zoom_out else 10 / 2.0)


def test_every_copy_of_the_stack_shows_the_middle_of_the_image_where_the_garment_lies():
    # A pull's start must be a pixel of its copy: the magnified copies of the old stack cut a garment's edge off.
    ring = [(W / 2 - 0.5 + 47 * math.cos(a), H / 2 - 0.5 + 47 * math.sin(a)) for a in np.linspace(0, 2 * np.pi, 24)]

    def inside(config: StackConfig, r: int, k: int, x: float, y: float) -> bool:
        u, v = image_to_copy_px(x, y, float(config.angles_rad[r]), config.span(k), W, H)
        return -0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5

    stack = StackConfig()
    assert all(inside(stack, r, k, x, y) for r in range(stack.rotations) for k in range(len(stack.scales))
               for x, y in ring)
    magnified = StackConfig(zoom_out=False)
    assert not inside(magnified, 0, 2, W / 2 + 40, H / 2)  # scale 2: 40 px right of the middle is off the copy


def test_a_checkpoint_that_does_not_name_its_zoom_is_read_with_the_magnified_stack_it_was_trained_on(tmp_path):
    from policies.checkpoint import save_checkpoint
    from policies.spatial_action_map import load_sam_checkpoint

    net = SpatialActionMapNet(NetworkConfig())
    legacy = {"rotations": 16, "scales": [1.0, 1.5, 2.0, 2.5, 3.0], "base_distance_px": 10.0}
    save_checkpoint(tmp_path / "old.pt", net, extra={"stack": legacy})
    assert load_sam_checkpoint(tmp_path / "old.pt").stack.zoom_out is False
    save_checkpoint(tmp_path / "new.pt", net, extra={"stack": {**legacy, "zoom_out": True}})
    assert load_sam_checkpoint(tmp_path / "new.pt").stack.zoom_out is True


def test_labelled_pulls_map_to_their_nearest_copy():
    config = StackConfig()
    assert config.nearest(0.40, 25.0) == (1, 3)  # 22.5 deg, scale 2.5
    assert config.nearest(-0.1, 9.0) == (0, 0)
    assert config.nearest(np.pi, 31.0) == (8, 4)


class _RedIsValue(torch.nn.Module):
    """A stand-in value net: the value of a pixel is its red channel."""

    config = NetworkConfig()

    def forward(self, rgb):
        return rgb[:, 0] / 255.0

    def eval(self):
        return self

    def to(self, **_):
        return self


def test_the_policy_takes_the_arg_max_over_the_stack_back_to_the_image():
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[200:220, 300:320] = (255, 0, 0)  # the best place, 20 px square in the frame
    mask = np.zeros((480, 640), bool)
    mask[150:330, 200:450] = True
    frame = Frame(rgb, np.ones((480, 640), np.float32), CameraIntrinsics(640, 480, 615, 615, 319.5, 239.5), 0.0)
    policy = SpatialActionMapPolicy(_RedIsValue(), StackConfig(rotations=4, scales=(1.0, 2.0)))
    decision = policy.act(frame, mask, k=3)
    a = decision.action
    assert 295 <= a.x_px <= 325 and 195 <= a.y_px <= 225
    assert len(decision.candidates) == 3


def test_the_value_of_a_given_pull_is_the_one_the_stack_gave_it():
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[150:330, 200:450, 0] = np.linspace(0, 200, 250).astype(np.uint8)  # values differ from pixel to pixel
    rgb[200:220, 300:320] = (255, 0, 0)
    mask = np.zeros((480, 640), bool)
    mask[150:330, 200:450] = True
    frame = Frame(rgb, np.ones((480, 640), np.float32), CameraIntrinsics(640, 480, 615, 615, 319.5, 239.5), 0.0)
    policy = SpatialActionMapPolicy(_RedIsValue(), StackConfig(rotations=4, scales=(1.0, 2.0)))
    candidates = policy.act(frame, mask, k=4).candidates
    values = policy.values_of(frame, candidates)
    assert values == pytest.approx([c.score for c in candidates], abs=1e-4)
    # A pull from the image's corner across it: the quarter-turned copy of scale 1 does not show that corner.
    assert np.isnan(policy.values_of(frame, [PullAction(5.0, 5.0, math.pi / 2, 40.0, 0.0)])[0])


def test_the_loss_trains_the_value_at_the_pull_and_the_background():
    torch.manual_seed(0)
    net = SpatialActionMapNet(NetworkConfig())
    rgb = torch.rand(2, 3, H, W) * 255
    mask = torch.zeros(2, H, W, dtype=torch.bool)
    mask[:, 30:70, 40:90] = True
    action = torch.tensor([[60.0, 50.0, 0.4, 25.0], [50.0, 40.0, -2.0, 12.0]])
    terms = spatial_action_map_loss(net, rgb, mask, action, torch.tensor([0.3, 0.1]), StackConfig())
    terms["total"].backward()
    assert terms["L_a"] > 0 and terms["L_b"] > 0
    assert all(p.grad is not None for p in net.value.parameters())


def test_a_pull_that_starts_outside_its_copy_does_not_train_the_value_of_a_border_pixel():
    torch.manual_seed(0)
    net = SpatialActionMapNet(NetworkConfig())
    rgb = torch.rand(2, 3, H, W) * 255
    mask = torch.ones(2, H, W, dtype=torch.bool)
    # The image's corner seen by the copy turned 45 degrees at scale 1 lies outside that copy.
    action = torch.tensor([[60.0, 50.0, 0.0, 20.0], [1.0, 1.0, math.pi / 4, 10.0]])
    u, v = image_to_copy_px(1.0, 1.0, math.pi / 4, StackConfig().span(0), W, H)
    assert not (0 <= round(u) < W and 0 <= round(v) < H)
    with torch.no_grad():
        first = spatial_action_map_loss(net, rgb, mask, action, torch.tensor([0.3, 0.1]), StackConfig())["L_a"]
        other = spatial_action_map_loss(net, rgb, mask, action, torch.tensor([0.3, 5.0]), StackConfig())["L_a"]
    assert first == pytest.approx(float(other))
