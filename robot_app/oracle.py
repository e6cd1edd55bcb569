"""The oracle: a planner with the simulator's privileged access.

At each step it tries K candidate pulls, each from the same snapshot of the
simulated cell, measures the true coverage each one reaches in the camera's
view (what a trial is scored by), and executes the best. Its candidates are
the top pulls of the action field and of the heuristic plus uniform random
ones, so it is at least as good as either on the state it sees (an upper
bound for a one-step-greedy learned policy).
Every tried pull is an outcome with its coverage change: the expert data
generator labels them at no extra cost (``robot_app/expert_data.py``).

It exists on the simulated cell only: a real garment cannot be put back.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from calibration.table_mapping import TableMapper
from drivers.errors import CalibrationError, ConfigError, PolicyError, SafetyError
from drivers.types import DEFAULT_PRESS_FORCE_N, Frame, PullAction, PullCommand, PullResult
from mock_hardware.cell import CellSnapshot, SimCell
from mock_hardware.drivers import MockArm
from policies.base import Policy, PolicyDecision, tell_table
from policies.geometry import PolicyImageSpec
from policies.store import PROPOSERS


# Nudged copies a candidate's expected gain is the mean of, for the ``oracle_expected`` policy.
EXPECTED_GAIN_NUDGES = 3


@dataclass(frozen=True)
class OracleConfig:
    candidates: int = 16  # K pulls tried a step
    from_action_field: int = 6
    from_heuristic: int = 4
    # The rest are uniform: a garment pixel, a direction, a length in the action field's range.
    press_force_n: float = DEFAULT_PRESS_FORCE_N
    seed: int = 0
    # 0: rank the candidates by the gain each reached. N > 0: by the mean gain of N nudged copies of each (start
    # within one policy pixel, direction 3 degrees, length 3 %), then execute the pull as given: what knowing
    # each pull's expected gain is worth, without choosing on the noise of the one outcome that is executed.
    nudges: int = 0

    def __post_init__(self) -> None:
        if self.nudges < 0:
            raise ConfigError(f"the oracle's nudges per candidate must be 0 or more, not {self.nudges}")
        if self.candidates < 1:
            raise ConfigError(f"the oracle needs at least one candidate a step, not {self.candidates}")
        if min(self.from_action_field, self.from_heuristic) < 0 or \
                self.from_action_field + self.from_heuristic > self.candidates:
            raise ConfigError(f"the oracle's {self.from_action_field} action-field and {self.from_heuristic} heuristic "
                              f"candidates must fit in its {self.candidates}")


@dataclass
class Outcome:
    """One tried pull: what the cell reached, and how."""

    action: PullAction  # camera pixels
    proposer: int  # index into PROPOSERS
    coverage_delta: float
    after: CellSnapshot
    command: PullCommand
    result: PullResult
    gain: float = 0.0  # change of the trier's objective: coverage, or IoU with an alignment target
    after_mask: np.ndarray | None = None  # the simulator's garment mask after the pull, when the objective drew it


Objective = Callable[[], float]


class MaskObjective:
    """An objective measured on the simulator's garment mask; it keeps the last mask it drew, so that a
    tried pull's mask is drawn once (``Outcome.after_mask``)."""

    def __init__(self, true_mask: Callable[[], np.ndarray], measure: Callable[[np.ndarray], float]) -> None:
        self.true_mask, self.measure = true_mask, measure
        self.last_mask: np.ndarray | None = None

    def __call__(self) -> float:
        self.last_mask = self.true_mask()
        return self.measure(self.last_mask)


class PullTrier:
    """Tries pulls on the simulated cell from its current state and puts it back."""

    def __init__(self, cell: SimCell, arm: "OracleArm", mapper: TableMapper, press_force_n: float,
                 objective: Objective | None = None) -> None:
        self.cell, self.arm, self.mapper = cell, arm, mapper
        self.press_force_n = press_force_n
        self.objective = objective  # what each tried pull is ranked by; None: coverage

    def try_all(self, proposals: Sequence[tuple[PullAction, int]]) -> list[Outcome]:
        """Each proposal run from the same state; refused ones (off the table, unreachable) are left out."""
        before = self.cell.snapshot()
        coverage_before = self.cell.coverage()
        objective_before = None if self.objective is None else self.objective()
        outcomes = []
        for action, proposer in proposals:
            # Every try starts from the restored state (a snapshot holds the solver's warm start too, so the
            # first try's outcome is the one the live state would reach).
            self.cell.restore(before)
            try:
                command = self.mapper.to_command(action, self.press_force_n)
                result = self.arm.pull_fresh(command)  # a blow-up is put back and refused by the arm
            except (CalibrationError, SafetyError):
                self.cell.restore(before)
                continue
            coverage_delta = self.cell.coverage() - coverage_before
            gain = coverage_delta if self.objective is None else self.objective() - objective_before
            after_mask = self.objective.last_mask if isinstance(self.objective, MaskObjective) else None
            outcomes.append(Outcome(action, proposer, coverage_delta, self.cell.snapshot(), command, result, gain,
                                    after_mask))
            self.cell.restore(before)
        return outcomes


def random_proposals(mask: np.ndarray, count: int, d_range_px: tuple[float, float],
                     rng: np.random.Generator) -> list[PullAction]:
    """Uniform pulls: a garment pixel (sub-pixel start), a direction, a length."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return []
    picks = rng.integers(len(xs), size=count)
    return [PullAction(float(xs[i] + rng.uniform(-0.5, 0.5)), float(ys[i] + rng.uniform(-0.5, 0.5)),
                       float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(*d_range_px)), 0.0) for i in picks]


def nudged(action: PullAction, rng: np.random.Generator, pixel_px: float, scale: float = 1.0) -> PullAction:
    """At most ``scale`` policy pixels (``pixel_px`` camera pixels each) of start, 3 x ``scale`` degrees and
    3 x ``scale`` % of length away: a pull no policy image tells from ``action``."""
    step = scale * pixel_px
    return PullAction(action.x_px + rng.uniform(-step, step), action.y_px + rng.uniform(-step, step),
                      action.theta_rad + np.radians(rng.uniform(-3.0, 3.0) * scale),
                      action.distance_px * (1.0 + rng.uniform(-0.03, 0.03) * scale), action.score)


def clipped(action: PullAction, d_range_px: tuple[float, float]) -> PullAction:
    """The pull with its length inside what the action field can say (so labels stay learnable)."""
    return PullAction(action.x_px, action.y_px, action.theta_rad, float(np.clip(action.distance_px, *d_range_px)),
                      action.score)


class Proposer:
    """The oracle's candidates on a frame: the learned field's and the heuristic's best, then uniform ones."""

    def __init__(self, config: OracleConfig, action_field: Policy | None, heuristic: Policy,
                 d_range_px: tuple[float, float]) -> None:
        self.config = config
        self.action_field, self.heuristic = action_field, heuristic
        self.d_range_px = d_range_px
        self.rng = np.random.default_rng([config.seed, 23])

    def set_target(self, target_mask: np.ndarray) -> None:
        for policy in (self.action_field, self.heuristic):
            if policy is not None:
                set_target = getattr(policy, "set_target", None)
                if set_target is None:
                    raise PolicyError(f"the oracle's proposer {policy.name} cannot align to a target")
                set_target(target_mask)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng([self.config.seed, seed, 23])

    def proposals(self, frame: Frame, mask: np.ndarray,
                  field_decision: PolicyDecision | None = None) -> list[tuple[PullAction, int]]:
        c = self.config
        out: list[tuple[PullAction, int]] = []
        if self.action_field is not None and c.from_action_field:
            decision = field_decision or self.action_field.act(frame, mask, k=c.from_action_field)
            out += [(clipped(a, self.d_range_px), PROPOSERS.index("action_field"))
                    for a in decision.candidates[: c.from_action_field]]
        if c.from_heuristic:
            decision = self.heuristic.act(frame, mask, k=c.from_heuristic)
            out += [(clipped(a, self.d_range_px), PROPOSERS.index("heuristic"))
                    for a in decision.candidates[: c.from_heuristic]]
        out += [(a, PROPOSERS.index("random")) for a in random_proposals(mask, c.candidates - len(out), self.d_range_px, self.rng)]
        return out


def policy_pixel_px(cell: SimCell, spec: PolicyImageSpec = PolicyImageSpec()) -> float:
    """One policy-image pixel, in camera pixels."""
    return cell.camera.intrinsics().width / spec.width


def camera_d_range_px(cell: SimCell, spec: PolicyImageSpec = PolicyImageSpec()) -> tuple[float, float]:
    """The action field's pull lengths in camera pixels."""
    scale = policy_pixel_px(cell, spec)
    lo, hi = spec.d_range_px
    return lo * scale, hi * scale


class OracleArm(MockArm):
    """The simulated tip, which executes a pull the oracle already tried by restoring its outcome.

    The physics is deterministic, so restoring is the same as running it
    again, at no cost.
    """

    def __init__(self, cell: SimCell, **kwargs) -> None:
        super().__init__(cell, **kwargs)
        self.tried: list[Outcome] = []

    def pull(self, command: PullCommand) -> PullResult:
        for outcome in self.tried:
            if _same_command(outcome.command, command):
                self.cell.restore(outcome.after)
                self.tried = []
                return outcome.result
        self.tried = []
        return super().pull(command)

    def pull_fresh(self, command: PullCommand) -> PullResult:
        """Run the pull in the physics, whatever was tried before."""
        return super().pull(command)


def _same_command(a: PullCommand, b: PullCommand) -> bool:
    return (np.allclose(a.start_base, b.start_base, atol=1e-9) and np.allclose(a.direction_base, b.direction_base, atol=1e-9)
            and abs(a.distance_m - b.distance_m) < 1e-9 and a.press_force_n == b.press_force_n)


def in_view_coverage(cell: SimCell, true_mask: Callable[[], np.ndarray]) -> MaskObjective:
    """The garment's true area in the camera's view over its flat area, from the simulator's own mask.

    A trial scores coverage from the camera, so cloth slid out of view does not count; the cell's projected
    area (``SimCell.coverage``) counts it, and an oracle ranked by that pushes garments over the view's edge.
    """
    from trials.coverage import flat_area_px, mask_coverage_px

    flat_px = flat_area_px(cell.flat_area_m2, cell.camera.intrinsics(), cell.camera.height_m)
    return MaskObjective(true_mask, lambda mask: mask_coverage_px(mask, flat_px))


class OraclePolicy:
    """Best of K tried pulls (``OracleConfig``), ranked by the true coverage each one reaches in the
    camera's view, or, once given an alignment target, by the true IoU with it."""

    # Its candidates are ranked by what each did when tried: the trial runner does not reorder them by
    # where unproductive pulls started (trials/runner.py), which would execute a pull known to be worse.
    ranks_by_outcome = True

    def __init__(self, cell: SimCell, arm: OracleArm, mapper: TableMapper, proposer: Proposer,
                 press_force_n: float, true_mask: Callable[[], np.ndarray], name: str = "oracle") -> None:
        self.name = name
        self.arm, self.proposer = arm, proposer
        self.trier = PullTrier(cell, arm, mapper, press_force_n, in_view_coverage(cell, true_mask))
        self.true_mask = true_mask  # the simulator's garment mask in camera pixels
        self.last_outcomes: list[Outcome] = []

    def set_target(self, target_mask: np.ndarray) -> None:
        """Rank by the true IoU with ``target_mask``; the proposers align too."""
        from policies.targets import iou

        self.trier.objective = MaskObjective(self.true_mask, lambda mask: iou(mask, target_mask))
        self.proposer.set_target(target_mask)

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        if not mask.any():
            raise PolicyError("the garment mask is empty: no garment in view, nothing to pull")
        proposals = self.proposer.proposals(frame, mask)
        if self.proposer.config.nudges:
            outcomes, values = self._tried_with_nudges(proposals)
        else:
            outcomes = self.trier.try_all(proposals)
            values = [o.gain for o in outcomes]
        if not outcomes:
            raise PolicyError("the oracle could execute none of its candidate pulls")
        order = sorted(range(len(outcomes)), key=lambda i: values[i], reverse=True)
        outcomes = [outcomes[i] for i in order]
        self.last_outcomes = outcomes
        self.arm.tried = list(outcomes)  # executing one restores the outcome it reached when tried
        ranked = [PullAction(o.action.x_px, o.action.y_px, o.action.theta_rad, o.action.distance_px, values[i])
                  for o, i in zip(outcomes, order)]
        return PolicyDecision(ranked[0], ranked[: max(k, 1)], None, time.perf_counter() - t0)

    def _tried_with_nudges(self, proposals: Sequence[tuple[PullAction, int]]) -> tuple[list[Outcome], list[float]]:
        """Each candidate tried as given and ``nudges`` times nudged; its value is the nudges' mean gain."""
        pixel_px = policy_pixel_px(self.trier.cell)
        outcomes, values = [], []
        for action, proposer in proposals:
            copies = [nudged(action, self.proposer.rng, pixel_px) for _ in range(self.proposer.config.nudges)]
            tried = self.trier.try_all([(action, proposer)] + [(c, proposer) for c in copies])
            if len(tried) < 2 or tried[0].action is not action:  # refused as given, or every copy refused
                continue
            outcomes.append(tried[0])
            values.append(float(np.mean([o.gain for o in tried[1:]])))
        return outcomes, values


@dataclass(frozen=True)
class OracleRequest:
    """The oracle as named on the command line: it becomes an ``OraclePolicy`` once a simulated cell exists."""

    config: OracleConfig = OracleConfig()
    checkpoint: str | None = None  # the action field that proposes; None: the shipped one, if any
    name: str = "oracle"

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        refuse_on_real_cell()
        raise AssertionError  # unreachable

    def bind(self, cell: SimCell, mapper: TableMapper, press_force_n: float, true_mask: Callable[[], np.ndarray],
             task: str = "smooth", **arm_options) -> tuple["OraclePolicy", OracleArm]:
        """The oracle and the arm it executes with, on ``cell``; ``true_mask`` gives the simulator's garment
        mask in camera pixels, which its tries are measured by. For alignment (``task="align"``) its proposers
        are the alignment ones."""
        from policies.action_field import ActionFieldPolicy
        from policies.align_heuristic import AlignHeuristicPolicy
        from policies.heuristic import HeuristicPolicy
        from policies.registry import make_policy, task_checkpoint

        weights = Path(self.checkpoint) if self.checkpoint else task_checkpoint("action_field", task)
        config = self.config
        field_policy = None
        if weights is not None and weights.exists():
            # The task's own pass: for alignment a fixed-target model runs one image (policies/registry.py).
            field_policy = (make_policy("action_field", checkpoint=weights, task="align") if task == "align"
                            else ActionFieldPolicy.from_checkpoint(weights))
            tell_table(field_policy, mapper.T_base_camera, mapper.plane)
        else:  # no network for the task: its share goes to the uniform candidates
            config = replace(config, from_action_field=0)
        arm = OracleArm(cell, **arm_options)
        heuristic = AlignHeuristicPolicy() if task == "align" else HeuristicPolicy()
        proposer = Proposer(config, field_policy, heuristic, camera_d_range_px(cell))
        return OraclePolicy(cell, arm, mapper, proposer, press_force_n, true_mask, self.name), arm


def refuse_on_real_cell() -> None:
    raise ConfigError("the oracle tries every candidate pull on a simulated copy of the garment and puts it back; "
                      "a real garment cannot be put back. Use it with the simulated cell (--cell sim)")
