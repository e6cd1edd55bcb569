"""The spatial-action-map baseline: its image stack, its choice, its loss."""

import math

import numpy as np
import pytest
import torch

from drivers.types import CameraIntrinsics, Frame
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


def test_a_pixel_lands_where_the_copy_transform_says_and_copy_x_is_the_pull_direction():
    config = StackConfig(rotations=8, scales=(1.0, 2.0))
    image = torch.zeros(1, 1, H, W)
    x, y = 70, 52
    image[0, 0, y, x] = 1.0
    pairs = [(r, s) for r in range(8) for s in range(2)]
    copies = transform_stack(image.expand(len(pairs), -1, -1, -1), stack_grid(config, W, H, pairs))
    for i, (r, s) in enumerate(pairs):
        angle, scale = float(config.angles_rad[r]), config.scales[s]
        u, v = image_to_copy_px(x, y, angle, scale, W, H)
        row, col = divmod(int(torch.argmax(copies[i, 0])), W)
        assert abs(col - u) <= 1.0 and abs(row - v) <= 1.0, (r, s)
        assert copy_to_image_px(u, v, angle, scale, W, H) == pytest.approx((x, y))
    # A step of d along the copy's +x is a step of d / scale along the image direction `angle`.
    angle, scale = float(config.angles_rad[3]), 2.0
    u, v = image_to_copy_px(x, y, angle, scale, W, H)
    x2, y2 = copy_to_image_px(u + 10, v, angle, scale, W, H)
    assert math.atan2(y2 - y, x2 - x) == pytest.approx(math.atan2(math.sin(angle), math.cos(angle)))
    assert math.hypot(x2 - x, y2 - y) == pytest.approx(10 / scale)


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
