"""When a trial stops: its action budget, a plateau of its metric, or a target reached.

The metric is coverage for smoothing and IoU with the target for alignment.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StopRule:
    max_actions: int = 10
    # Plateau: the metric has not risen by more than epsilon over the best
    # so far for this many consecutive actions.
    plateau_epsilon: float = 0.01
    plateau_actions: int = 3
    target_value: float | None = 0.98
    metric: str = "coverage"

    @classmethod
    def for_alignment(cls, max_actions: int = 36, plateau_epsilon: float = 0.01, plateau_actions: int = 10,
                      target_value: float | None = 0.95) -> "StopRule":
        """The paper's 36 actions; alignment gains come late (whole-garment turns after the smoothing,
        sometimes through a brief fold), so its plateau waits longer than smoothing's."""
        return cls(max_actions, plateau_epsilon, plateau_actions, target_value, "IoU")

    @classmethod
    def for_task(cls, task: str) -> "StopRule":
        """The default rule of a task: smoothing's or alignment's."""
        return cls.for_alignment() if task == "align" else cls()

    def reason(self, values: list[float], actions_done: int) -> str | None:
        """Why to stop now, or None to go on. ``values[0]`` is the metric before any action."""
        if self.target_value is not None and values and values[-1] >= self.target_value:
            return f"target {self.metric} {self.target_value:.2f} reached"
        if actions_done >= self.max_actions:
            return f"{self.max_actions} actions made"
        n = self.plateau_actions
        if n > 0 and len(values) > n:
            best_before = max(values[: -n])
            if max(values[-n:]) <= best_before + self.plateau_epsilon:
                return f"plateau: no {self.metric} gain above {self.plateau_epsilon:.3f} in {n} actions"
        return None
