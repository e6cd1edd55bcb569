"""When a trial stops: ten actions, a coverage plateau, or a target reached."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StopRule:
    max_actions: int = 10
    # Plateau: coverage has not risen by more than epsilon over the best
    # so far for this many consecutive actions.
    plateau_epsilon: float = 0.01
    plateau_actions: int = 3
    target_coverage: float | None = 0.98

    def reason(self, coverages: list[float], actions_done: int) -> str | None:
        """Why to stop now, or None to go on. ``coverages[0]`` is before any action."""
        if self.target_coverage is not None and coverages and coverages[-1] >= self.target_coverage:
            return f"target coverage {self.target_coverage:.2f} reached"
        if actions_done >= self.max_actions:
            return f"{self.max_actions} actions made"
        n = self.plateau_actions
        if n > 0 and len(coverages) > n:
            best_before = max(coverages[: -n])
            if max(coverages[-n:]) <= best_before + self.plateau_epsilon:
                return f"plateau: no gain above {self.plateau_epsilon:.3f} in {n} actions"
        return None
