"""The one interface the trial runner uses to ask any policy for a pull."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.errors import PolicyError
from drivers.types import Frame, PullAction



@dataclass(frozen=True)
class ActionField:
    """Dense maps at the frame's resolution: every pixel is a pull.

    ``theta_rad`` follows the image convention (from +x towards +y).
    """

    score: np.ndarray  # (H, W) float32
    theta_rad: np.ndarray  # (H, W) float32
    distance_px: np.ndarray  # (H, W) float32


@dataclass
class PolicyDecision:
    """The chosen pull and the ranked alternatives, in frame pixels."""

    action: PullAction
    candidates: list[PullAction] = field(default_factory=list)  # best first, action included
    field: ActionField | None = None
    decision_time_s: float = 0.0


@runtime_checkable
class Policy(Protocol):
    name: str

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        """Rank pulls on the garment (``mask`` True) and choose the best."""
        ...


def tell_table(policy: object, T_base_camera: np.ndarray, plane) -> None:
    """Tell a policy that reads the cloth's height (from the depth image) where the table is; the others do not
    ask (``plane``: a calibration.plane.TablePlane in the base frame)."""
    set_table = getattr(policy, "set_table", None)
    if set_table is not None:
        set_table(T_base_camera, plane)


def check_length_scale(scale: float) -> float:
    """A pull-length factor of a policy, checked."""
    if not 0.25 <= scale <= 4.0:
        raise PolicyError(f"pull length scale {scale} is outside 0.25-4: give a factor such as 1.4 (1: as the policy says)")
    return float(scale)


def top_k_in_mask(score: np.ndarray, mask: np.ndarray, k: int, min_separation_px: float = 3.0) -> list[tuple[int, int]]:
    """(row, col) of the k best scores inside the mask, a few pixels apart (greedy, best first)."""
    if not mask.any() or k < 1:
        return []
    h, w = score.shape
    flat = np.where(mask, score, -np.inf).ravel()
    inside = int(mask.sum())
    # A disk of the separation around each pick is taken out; its offsets, once.
    reach = int(np.ceil(min_separation_px))
    dy, dx = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    near = dy**2 + dx**2 < min_separation_px**2
    dy, dx = dy[near], dx[near]
    taken = np.zeros(h * w, bool)
    picks: list[tuple[int, int]] = []
    # Sort the best few hundred pixels first; the rest only when they hold too few picks.
    shortlist = min(inside, 64 * k)
    order = np.argpartition(flat, flat.size - shortlist)[flat.size - shortlist :]
    order = order[np.argsort(-flat[order], kind="stable")]
    for attempt in range(2):
        for index in order.tolist():
            if taken[index]:
                continue
            r, c = divmod(index, w)
            picks.append((r, c))
            if len(picks) == k:
                return picks
            rows, cols = r + dy, c + dx
            keep = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
            taken[rows[keep] * w + cols[keep]] = True
        if shortlist == inside or attempt:
            break
        rest = np.argsort(-flat, kind="stable")[:inside]
        order = rest[~np.isin(rest, order)]
    return picks


def actions_from_field(fld: ActionField, mask: np.ndarray, k: int, min_separation_px: float = 3.0) -> list[PullAction]:
    return [
        PullAction(float(c), float(r), float(fld.theta_rad[r, c]), float(fld.distance_px[r, c]), float(fld.score[r, c]))
        for r, c in top_k_in_mask(fld.score, mask, k, min_separation_px)
    ]
