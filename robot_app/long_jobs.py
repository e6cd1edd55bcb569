"""How a long resumable job (data generation, an evaluation, training) stops when asked to."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from drivers.errors import JobInterrupted
from robot_app.trial_safety import sigterm_raises


class _Sigterm(BaseException):
    """SIGTERM, raised in the main process where it is waiting."""


@contextlib.contextmanager
def stops_cleanly(resume_hint: str) -> Iterator[None]:
    """Ctrl-C and SIGTERM end the job as one JobInterrupted that says ``resume_hint``.

    SIGTERM has to raise: killed outright, the main process left its pool's
    workers running their scenes with no one to take the results. Raised, it
    leaves the pool's ``with``, which terminates them. What the job committed
    stays (stores and result files are written so that a kill loses at most
    the scene in hand).
    """
    with sigterm_raises(_Sigterm):
        try:
            yield
        except _Sigterm:
            raise JobInterrupted(f"SIGTERM; {resume_hint}", 143) from None
        except KeyboardInterrupt:
            raise JobInterrupted(f"Ctrl-C; {resume_hint}", 130) from None
