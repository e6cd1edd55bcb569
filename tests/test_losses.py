import math

import pytest
import numpy as np
import torch

from policies.losses import LossWeights, action_field_loss, enlarged_action_mask, forward_warp


def smooth_l1(x: float) -> float:
    return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5


def test_enlarged_action_mask_is_a_radius_3_disk_clipped_to_the_garment():
    garment = torch.ones(1, 11, 11, dtype=torch.bool)
    garment[0, :, 7:] = False  # garment stops at column 6
    m = enlarged_action_mask(torch.tensor([[5.0, 5.0]]), garment, radius=3)[0]
    expected = np.zeros((11, 11))
    for r in range(11):
        for c in range(7):
            expected[r, c] = (r - 5) ** 2 + (c - 5) ** 2 <= 9
    assert np.array_equal(m.numpy(), expected)
    assert expected.sum() == 29 - 6  # full disk of 29 pixels, 6 beyond column 6


def _setup(H=5, W=5):
    garment = torch.zeros(1, H, W, dtype=torch.bool)
    garment[0, 1:4, 1:4] = True  # 9 garment pixels, 16 background
    out = {
        "score": torch.full((1, H, W), 0.5),
        "sin": torch.full((1, H, W), 0.6),
        "cos": torch.full((1, H, W), 0.6),
        "distance_px": torch.full((1, H, W), 20.0),
    }
    action = torch.tensor([[2.0, 2.0, math.pi / 2, 10.0]])  # centre, straight down (+y), 10 px
    return garment, out, action


def test_each_loss_term_matches_a_hand_computation():
    garment, out, action = _setup()
    w = LossWeights(radius_px=1)  # disk of radius 1: the centre and its 4 neighbours, all garment
    t = action_field_loss(out, garment, action, torch.tensor([0.1]), d_base_px=10.0, weights=w)
    # Each term is the mean over its own mask: 5 action pixels, 16 background pixels.
    assert math.isclose(t["L_a"].item(), smooth_l1(0.5 - 0.1), rel_tol=1e-6)
    assert math.isclose(t["L_b"].item(), smooth_l1(0.5 + 1.0), rel_tol=1e-6)
    assert math.isclose(t["L_sin"].item(), smooth_l1(0.6 - 1.0), rel_tol=1e-6)
    assert math.isclose(t["L_cos"].item(), smooth_l1(0.6 - 0.0), abs_tol=1e-7)
    assert math.isclose(t["L_p"].item(), (0.72 - 1.0) ** 2, rel_tol=1e-6)
    assert math.isclose(t["L_distance"].item(), smooth_l1(2.0 - 1.0), rel_tol=1e-6)
    expected_total = (t["L_a"] + 0.001 * t["L_b"] + 0.1 * (t["L_sin"] + t["L_cos"] + t["L_p"]) + 0.1 * t["L_distance"]).item()
    assert math.isclose(t["total"].item(), expected_total, rel_tol=1e-6)
    assert "L_shape" not in t


def test_the_literal_whole_image_mean_divides_by_every_pixel():
    garment, out, action = _setup()
    t = action_field_loss(out, garment, action, torch.tensor([0.1]), 10.0, LossWeights(radius_px=1, mask_mean=False))
    n = 25.0
    assert math.isclose(t["L_a"].item(), 5 * smooth_l1(0.5 - 0.1) / n, rel_tol=1e-6)
    assert math.isclose(t["L_b"].item(), 16 * smooth_l1(0.5 + 1.0) / n, rel_tol=1e-6)
    assert math.isclose(t["L_p"].item(), 5 * (0.72 - 1.0) ** 2 / n, rel_tol=1e-6)
    assert math.isclose(t["L_distance"].item(), 5 * smooth_l1(2.0 - 1.0) / n, rel_tol=1e-6)


def test_mask_mean_weighs_every_action_pixel_of_a_batch_equally():
    # Two samples, one pull at the centre (5 pixels) and one in a corner of
    # the garment (3 pixels): the mean is over all 8 action pixels.
    garment, out, _ = _setup()
    garment, out = garment.repeat(2, 1, 1), {k: v.repeat(2, 1, 1) for k, v in out.items()}
    action = torch.tensor([[2.0, 2.0, 0.0, 10.0], [1.0, 1.0, 0.0, 10.0]])
    t = action_field_loss(out, garment, action, torch.tensor([0.1, 0.3]), 10.0, LossWeights(radius_px=1))
    expected = (5 * smooth_l1(0.5 - 0.1) + 3 * smooth_l1(0.5 - 0.3)) / 8
    assert math.isclose(t["L_a"].item(), expected, rel_tol=1e-6)


def test_shape_loss_is_added_with_its_weight():
    garment, out, action = _setup()
    target = torch.zeros(1, 5, 5)
    w = LossWeights(lambda_s=25.0)
    t = action_field_loss(out, garment, action, torch.tensor([0.1]), 10.0, w, target_mask=target)
    base = action_field_loss(out, garment, action, torch.tensor([0.1]), 10.0, LossWeights())
    assert math.isclose(t["total"].item(), base["total"].item() + 25.0 * t["L_shape"].item(), rel_tol=1e-6)
    # d * (cos, sin) = 20 * (0.6, 0.6) = 12 px: everything leaves the 5x5 image.
    assert math.isclose(t["L_shape"].item(), 0.0, abs_tol=1e-9)


def test_integer_shift_moves_a_mask_exactly():
    mask = torch.zeros(1, 8, 10)
    mask[0, 2:5, 1:4] = 1.0
    warped = forward_warp(mask, torch.full((1, 8, 10), 3.0), torch.full((1, 8, 10), -1.0))
    expected = torch.zeros(1, 8, 10)
    expected[0, 1:4, 4:7] = 1.0
    assert torch.equal(warped, expected)


def test_warp_conserves_mass_away_from_the_border():
    torch.manual_seed(0)
    mask = torch.zeros(2, 20, 20)
    mask[:, 6:14, 6:14] = torch.rand(2, 8, 8)
    dx, dy = torch.rand(2, 20, 20) * 3 - 1.5, torch.rand(2, 20, 20) * 3 - 1.5
    warped = forward_warp(mask, dx, dy)
    assert torch.allclose(warped.sum(dim=(1, 2)), mask.sum(dim=(1, 2)), rtol=1e-5)
    # A half-pixel shift splits a pixel's value equally between two neighbours.
    one = torch.zeros(1, 5, 5)
    one[0, 2, 2] = 1.0
    half = forward_warp(one, torch.full((1, 5, 5), 0.5), torch.zeros(1, 5, 5))
    assert torch.isclose(half[0, 2, 2], torch.tensor(0.5)) and torch.isclose(half[0, 2, 3], torch.tensor(0.5))


def test_warp_gradient_matches_finite_differences():
    torch.manual_seed(1)
    mask = torch.rand(1, 6, 6, dtype=torch.double)
    # Keep targets away from integer boundaries, where floor() jumps.
    dx = (torch.rand(1, 6, 6, dtype=torch.double) * 0.6 + 0.2).requires_grad_()
    dy = (torch.rand(1, 6, 6, dtype=torch.double) * 0.6 + 0.2).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: forward_warp(mask, a, b), (dx, dy), eps=1e-6, atol=1e-5)


def _opposite_pulls_under_a_plus_x_field():
    """A 9x9 garment, a field pointing along +x everywhere, pulls +x and -x from its centre."""
    H = W = 9
    out = {"score": torch.zeros(2, H, W), "sin": torch.zeros(2, H, W), "cos": torch.ones(2, H, W),
           "distance_px": torch.full((2, H, W), 10.0)}
    action = torch.tensor([[4.0, 4.0, 0.0, 10.0], [4.0, 4.0, math.pi, 10.0]])
    return out, torch.ones(2, H, W), action


def test_label_weighting_lets_the_better_pull_steer_the_field():
    # Two pulls on one pixel's disk in opposite directions; the field points
    # along +x. Unweighted both count the same; weighted by label the +x pull
    # (label 0.3) outweighs the -x one (label 0.1) and the loss is smaller.
    out, garment, action = _opposite_pulls_under_a_plus_x_field()
    label = torch.tensor([0.3, 0.1])
    plain = action_field_loss(out, garment, action, label, 10.0, LossWeights(radius_px=1))
    weighted = action_field_loss(out, garment, action, label, 10.0, LossWeights(radius_px=1, action_weighting="label"))
    # cos term per pixel: 0 for the +x pull, SmoothL1(2) = 1.5 for the -x one.
    assert float(plain["L_cos"]) == pytest.approx(0.75)
    assert float(weighted["L_cos"]) == pytest.approx(1.5 * 0.1 / 0.4)
    # The score terms do not change.
    assert float(weighted["L_a"]) == pytest.approx(float(plain["L_a"]))
    with pytest.raises(ValueError, match="action_weighting"):
        action_field_loss(out, garment, action, label, 10.0, LossWeights(action_weighting="best"))


def test_field_weighting_scores_the_pull_the_field_would_make():
    # Two pulls from one pixel: along the predicted field (+x, label 0.3) and
    # against it (-x, label -0.2). With field weighting only the first labels
    # the score; the second gets weight cos^2(180 deg) clamped to 0.
    out, garment, action = _opposite_pulls_under_a_plus_x_field()
    label = torch.tensor([0.3, -0.2])
    plain = action_field_loss(out, garment, action, label, 10.0, LossWeights(radius_px=1))
    field = action_field_loss(out, garment, action, label, 10.0, LossWeights(radius_px=1, score_weighting="field"))
    sl1 = lambda x: 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5
    assert float(plain["L_a"]) == pytest.approx((sl1(0.3) + sl1(0.2)) / 2)
    assert float(field["L_a"]) == pytest.approx(sl1(0.3))
    # A pull at 60 degrees to the field weighs cos^2 = 1/4.
    action_60 = torch.tensor([[4.0, 4.0, 0.0, 10.0], [4.0, 4.0, math.pi / 3, 10.0]])
    field_60 = action_field_loss(out, garment, action_60, label, 10.0, LossWeights(radius_px=1, score_weighting="field"))
    assert float(field_60["L_a"]) == pytest.approx((sl1(0.3) + 0.25 * sl1(0.2)) / 1.25)


def _two_pulls_on_one_image(score_first: float, score_second: float):
    """One 9x9 garment, a +x field, two +x pulls at (2, 4) and (6, 4) with the given scores on their disks."""
    garment = torch.ones(2, 9, 9, dtype=torch.bool)
    score = torch.zeros(2, 9, 9)
    score[:, :, :4] = score_first
    score[:, :, 4:] = score_second
    out = {"score": score.requires_grad_(), "sin": torch.zeros(2, 9, 9), "cos": torch.ones(2, 9, 9),
           "distance_px": torch.full((2, 9, 9), 10.0)}
    action = torch.tensor([[2.0, 4.0, 0.0, 10.0], [6.0, 4.0, 0.0, 10.0]])
    return out, garment, action


def test_ranking_term_is_small_when_the_better_pull_scores_higher_and_pushes_it_up():
    label = torch.tensor([0.4, 0.0])  # the first pull gained more
    group = torch.tensor([0, 0])
    w = LossWeights(radius_px=1, lambda_rank=1.0, rank_temperature=0.1)
    right, garment, action = _two_pulls_on_one_image(0.4, 0.0)
    wrong, _, _ = _two_pulls_on_one_image(0.0, 0.4)
    l_right = action_field_loss(right, garment, action, label, 10.0, w, group=group)["L_rank"]
    l_wrong = action_field_loss(wrong, garment, action, label, 10.0, w, group=group)["L_rank"]
    # Scores that equal the labels leave only the target's own entropy (ListNet's minimum).
    target = torch.softmax(label / 0.1, dim=0)
    assert float(l_right.detach()) == pytest.approx(float(-(target * target.log()).sum()), rel=1e-4)
    assert float(l_wrong.detach()) > 3.0
    l_wrong.backward()
    grad = wrong["score"].grad  # row i: the maps gathered for pull i (grouped training gathers one image's maps per pull)
    assert float(grad[0, 4, 2]) < 0 < float(grad[1, 4, 6])  # descent raises the better pull's disk, lowers the other


def test_ranking_term_compares_pulls_of_one_image_only_and_along_the_field():
    out, garment, action = _two_pulls_on_one_image(0.0, 0.4)
    label = torch.tensor([0.4, 0.0])
    w = LossWeights(radius_px=1, lambda_rank=1.0)
    # Each pull its own image (or no grouping given): nothing to rank.
    assert float(action_field_loss(out, garment, action, label, 10.0, w, group=torch.tensor([0, 1]))["L_rank"]) == 0.0
    assert float(action_field_loss(out, garment, action, label, 10.0, w)["L_rank"]) == 0.0
    # A pull against the field (-x) leaves the list: one pull left, nothing to rank.
    against = action.clone()
    against[0, 2] = math.pi
    assert float(action_field_loss(out, garment, against, label, 10.0, w, group=torch.tensor([0, 0]))["L_rank"]) == 0.0
    # Off by default: the paper's losses.
    assert "L_rank" not in action_field_loss(out, garment, action, label, 10.0, LossWeights(radius_px=1))
