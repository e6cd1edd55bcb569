"""The paper's losses (SPEC section 3), written with tensor ops.

The paper writes every term as "Mean(SmoothL1(pred * M, gt * M))". Taken
literally that is a mean over all pixels of the image, and the enlarged
action mask covers ~29 of the 12,288 pixels of a 128x96 image: the action
terms then weigh 1/400 of what they should against weight decay and the
background term, and a first training run on 1.8k samples collapsed to one
constant angle and length. By default each term is therefore the mean over
its mask's pixels (``mask_mean``); ``mask_mean = False`` gives the literal
whole-image mean. The distance loss is taken in units of the distance head's base d_b so
that it is on the scale of the angle terms; lambda_p is not given in the
paper (it was grid-searched) and defaults to 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from drivers.errors import ConfigError


@dataclass(frozen=True)
class LossWeights:
    lambda_b: float = 0.001
    lambda_p: float = 1.0
    lambda_a: float = 0.1
    lambda_d: float = 0.1
    lambda_s: float = 0.0  # 0 for smoothing, 25 for alignment
    radius_px: int = 3
    mask_mean: bool = True  # mean over the mask's pixels, not the whole image (see the module note)
    # "label": the angle and distance terms weigh each pull by its (non-negative)
    # score label, so the field imitates the pulls that helped most rather than the
    # average helpful one; "none": every kept pull the same (the paper's text).
    action_weighting: str = "none"
    # "field": the score term weighs each pull by how closely it agrees with the
    # direction the field itself predicts at its start (cos^2 of the angle
    # between them, 0 beyond 90 degrees; the prediction is not differentiated),
    # so the score estimates the gain of the pull the policy would make there,
    # not of a random one. Meant with negatives kept (prune.drop_negative =
    # false): a proposed pull that hurts must be able to score low.
    # "none": every pull the same (the paper's text).
    score_weighting: str = "none"
    # Listwise ranking term (ListNet) over each image's labelled pulls: the
    # softmax of the scores at their start disks is pulled towards the
    # softmax of their labels, both at temperature rank_temperature (label
    # units, after score_scale). The pointwise term fits each pull's gain on
    # its own; a policy only needs the best of a state's pulls scored highest,
    # and expert data labels K pulls per state for exactly that. Pulls whose
    # direction disagrees with the field's at their start by more than
    # rank_max_angle_deg stay out of the list: the score there rates the
    # field's own pull, not theirs. 0 disables it (the paper's losses).
    lambda_rank: float = 0.0
    rank_temperature: float = 0.1
    rank_max_angle_deg: float = 60.0

    def __post_init__(self) -> None:
        negative = [f"{name} {getattr(self, name)}" for name in ("lambda_b", "lambda_p", "lambda_a", "lambda_d",
                                                                  "lambda_s", "lambda_rank") if getattr(self, name) < 0]
        if negative:
            raise ConfigError(f"loss weights cannot be negative: {', '.join(negative)}; give 0 to switch a term off")
        if self.radius_px < 0 or self.rank_temperature <= 0:
            raise ConfigError(f"radius_px {self.radius_px} must be 0 or more and rank_temperature "
                              f"{self.rank_temperature} above 0")


def enlarged_action_mask(action_xy: torch.Tensor, garment: torch.Tensor, radius: int = 3) -> torch.Tensor:
    """M_EAction = (M_Action * K) > 0 inside the garment mask.

    ``action_xy`` (B, 2) holds the action's pixel (x column, y row); K is
    the disk i^2 + j^2 <= r^2.
    """
    B, H, W = garment.shape
    ys = torch.arange(H, device=garment.device).view(1, H, 1)
    xs = torch.arange(W, device=garment.device).view(1, 1, W)
    px = torch.round(action_xy[:, 0]).view(B, 1, 1)
    py = torch.round(action_xy[:, 1]).view(B, 1, 1)
    disk = (xs - px) ** 2 + (ys - py) ** 2 <= radius**2
    return (disk & garment.bool()).float()


def _masked_mean(per_pixel: torch.Tensor, mask: torch.Tensor, mask_mean: bool) -> torch.Tensor:
    """Mean of a per-pixel loss over the batch's masked pixels (or over every pixel)."""
    total = (per_pixel * mask).sum()
    return total / mask.sum().clamp(min=1.0) if mask_mean else total / per_pixel.numel()


def _masked_smooth_l1(pred: torch.Tensor, target: torch.Tensor | float, mask: torch.Tensor, mask_mean: bool) -> torch.Tensor:
    """SmoothL1 on the mask's support; a non-binary mask weighs the pixels of that support."""
    if not torch.is_tensor(target):
        target = torch.full_like(pred, float(target))
    support = (mask > 0).to(pred.dtype)
    return _masked_mean(F.smooth_l1_loss(pred * support, target * support, reduction="none"), mask, mask_mean)


def forward_warp(mask: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """Splat every pixel's value bilinearly onto the 4 neighbours of its target.

    The paper's Algorithm 1: pixel (x, y) moves to (x + dx, y + dy); its
    value is shared among floor/ceil neighbours with bilinear weights.
    Values landing outside the image are lost. Differentiable in dx, dy
    through the weights.
    """
    B, H, W = mask.shape
    ys, xs = torch.meshgrid(
        torch.arange(H, device=mask.device, dtype=dx.dtype), torch.arange(W, device=mask.device, dtype=dx.dtype), indexing="ij"
    )
    xt, yt = xs + dx, ys + dy
    x0, y0 = torch.floor(xt), torch.floor(yt)
    wx1, wy1 = xt - x0, yt - y0
    wx0, wy0 = 1 - wx1, 1 - wy1
    out = torch.zeros(B, H * W, dtype=mask.dtype, device=mask.device)
    for ox, oy, weight in ((0, 0, wx0 * wy0), (1, 0, wx1 * wy0), (0, 1, wx0 * wy1), (1, 1, wx1 * wy1)):
        xi, yi = x0 + ox, y0 + oy
        inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
        index = (yi.clamp(0, H - 1) * W + xi.clamp(0, W - 1)).long().view(B, -1)
        value = (mask * weight * inside).view(B, -1)
        out = out.scatter_add(1, index, value)
    return out.view(B, H, W)


def _pull_weights(score_label: torch.Tensor, mode: str) -> torch.Tensor:
    """Per-pull weight of the angle and distance terms, mean 1 over the batch."""
    if mode == "none":
        return torch.ones_like(score_label)
    if mode == "label":
        w = score_label.clamp(min=0.0)
        return w / w.mean() if float(w.sum()) > 0 else torch.ones_like(score_label)
    raise ValueError(f"unknown action_weighting {mode!r}; use none or label")


def _agreement_weights(out: dict[str, torch.Tensor], action: torch.Tensor, mode: str) -> torch.Tensor:
    """Per-pull weight of the score term: agreement of the pull with the predicted field."""
    if mode == "none":
        return torch.ones(len(action), device=action.device)
    if mode != "field":
        raise ValueError(f"unknown score_weighting {mode!r}; use none or field")
    return _field_agreement(out, action).clamp(min=0.0) ** 2


def disk_scores(score: torch.Tensor, m_e: torch.Tensor) -> torch.Tensor:
    """(B,) mean predicted score over each pull's enlarged action disk."""
    return (score * m_e).sum(dim=(1, 2)) / m_e.sum(dim=(1, 2)).clamp(min=1.0)


def listwise_ranking_loss(pred: torch.Tensor, label: torch.Tensor, group: torch.Tensor, keep: torch.Tensor,
                          temperature: float) -> torch.Tensor:
    """ListNet cross-entropy per group of pulls (one group per image), averaged over groups of two or more."""
    losses = []
    for g in torch.unique(group):
        rows = (group == g) & keep
        if int(rows.sum()) < 2:
            continue
        target = torch.softmax(label[rows] / temperature, dim=0)
        losses.append(-(target * torch.log_softmax(pred[rows] / temperature, dim=0)).sum())
    return torch.stack(losses).mean() if losses else pred.sum() * 0.0


def _field_agreement(out: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
    """(B,) cosine between each pull's direction and the field's at its start pixel (not differentiated)."""
    B, H, W = out["sin"].shape
    rows = action[:, 1].round().long().clamp(0, H - 1)
    cols = action[:, 0].round().long().clamp(0, W - 1)
    batch = torch.arange(B, device=action.device)
    with torch.no_grad():
        pred = torch.atan2(out["sin"][batch, rows, cols], out["cos"][batch, rows, cols])
        return torch.cos(action[:, 2] - pred)


def action_field_loss(
    out: dict[str, torch.Tensor],
    garment: torch.Tensor,
    action: torch.Tensor,
    score_label: torch.Tensor,
    d_base_px: float,
    weights: LossWeights = LossWeights(),
    target_mask: torch.Tensor | None = None,
    group: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """All terms and the total.

    ``action`` (B, 4): x_px, y_px, theta_rad, distance_px of the labelled
    pull; ``score_label`` (B,): its gt_s; ``group`` (B,): which image (state)
    each pull belongs to, for the ranking term (without it every pull is its
    own image and the term is 0).
    """
    garment_f = garment.float()
    m_e = enlarged_action_mask(action[:, :2], garment, weights.radius_px)
    m_b = 1.0 - garment_f
    gt_s = score_label.view(-1, 1, 1).expand_as(m_e)
    theta = action[:, 2].view(-1, 1, 1).expand_as(m_e)
    gt_d = (action[:, 3] / d_base_px).view(-1, 1, 1).expand_as(m_e)

    mm = weights.mask_mean
    m_score = m_e * _agreement_weights(out, action, weights.score_weighting).view(-1, 1, 1)
    l_a = _masked_smooth_l1(out["score"], gt_s, m_score, mm)
    l_b = _masked_smooth_l1(out["score"], -1.0, m_b, mm)
    m_act = m_e * _pull_weights(score_label, weights.action_weighting).view(-1, 1, 1)
    l_sin = _masked_smooth_l1(out["sin"], torch.sin(theta), m_act, mm)
    l_cos = _masked_smooth_l1(out["cos"], torch.cos(theta), m_act, mm)
    l_p = _masked_mean(((out["sin"] ** 2 + out["cos"] ** 2) - 1.0) ** 2, m_act, mm)
    l_d = _masked_smooth_l1(out["distance_px"] / d_base_px, gt_d, m_act, mm)
    l_score = l_a + weights.lambda_b * l_b
    l_angle = l_sin + l_cos + weights.lambda_p * l_p
    total = l_score + weights.lambda_a * l_angle + weights.lambda_d * l_d
    terms = {"L_a": l_a, "L_b": l_b, "L_score": l_score, "L_sin": l_sin, "L_cos": l_cos, "L_p": l_p,
             "L_angle": l_angle, "L_distance": l_d}
    if weights.lambda_s > 0:
        if target_mask is None:
            raise ValueError("lambda_s > 0 needs the target masks")
        d = out["distance_px"]
        warped = forward_warp(garment_f, d * out["cos"], d * out["sin"])
        l_s = F.mse_loss(warped, target_mask.float())
        terms["L_shape"] = l_s
        total = total + weights.lambda_s * l_s
    if weights.lambda_rank > 0:
        keep = _field_agreement(out, action) >= math.cos(math.radians(weights.rank_max_angle_deg))
        groups = group if group is not None else torch.arange(len(action), device=action.device)
        l_rank = listwise_ranking_loss(disk_scores(out["score"], m_e), score_label, groups, keep,
                                       weights.rank_temperature)
        terms["L_rank"] = l_rank
        total = total + weights.lambda_rank * l_rank
    terms["total"] = total
    return terms
