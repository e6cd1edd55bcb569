"""A long data run survives one seed's unexpected failure: that seed is reported and left out, the run goes on.

Generation runs for hours unattended; a fault the simulator or a library meets on one seed in thousands
(a degenerate fold, a solver blow-up nobody caught) should cost that seed, not the night. A deliberate
robot-app error (bad input, a missing checkpoint) still ends the run at once with its message, and so do a
few failures in a row: then something is wrong with every seed, not with one.

The same holds for an evaluation's trials (``what="trial"``): one trial's fault costs that trial, which runs
again when the same command is run again.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from drivers.errors import RobotAppError

C = TypeVar("C")
R = TypeVar("R")

MAX_FAILURES_IN_A_ROW = 3


class RunIncomplete(RobotAppError):
    """Some seeds (or trials) failed; every other one is in the store (or the results)."""


def run_seed(work: Callable[[int, C], R], seed: int, config: C) -> tuple[int, R | None, str | None]:
    """(seed, what ``work`` returned, None), or (seed, None, the traceback) when it raised unexpectedly."""
    try:
        return seed, work(seed, config), None
    except RobotAppError:
        raise
    except Exception:  # any other fault belongs to this seed; SeedFailures reports it
        return seed, None, traceback.format_exc()


class SeedFailures:
    """The failed seeds (or trials: ``what``) of one run: each reported as it happens, all of them at the end."""

    def __init__(self, out: Path, what: str = "seed") -> None:
        self.out = out
        self.what = what
        self.failed: list[int | str] = []
        self.in_a_row = 0

    def note(self, seed: int | str, error: str | None) -> None:
        if error is None:
            self.in_a_row = 0
            return
        self.failed.append(seed)
        self.in_a_row += 1
        last = error.strip().splitlines()[-1]
        print(f"\n{self.what} {seed} failed and was left out ({last}):\n{error}", file=sys.stderr, flush=True)
        if self.in_a_row >= MAX_FAILURES_IN_A_ROW:
            raise RunIncomplete(
                f"{self.in_a_row} {self.what}s in a row failed ({', '.join(map(str, self.failed[-self.in_a_row:]))}; "
                f"the last: {last}); stopped, since every {self.what} seems to fail. {self.out} keeps every "
                f"{self.what} finished before; fix the cause shown above and run the same command again to go on")

    def finish(self) -> None:
        if self.failed:
            raise RunIncomplete(
                f"{len(self.failed)} {self.what}(s) failed and were left out ({', '.join(map(str, self.failed))}; tracebacks "
                f"above); {self.out} holds every other {self.what}. Run the same command again to retry them")
