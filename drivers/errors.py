"""One small error hierarchy for the whole application.

Every message should say what happened *and* what the user can do next;
the CLI prints ``str(error)`` and exits non-zero without a traceback.
"""

from __future__ import annotations


class RobotAppError(Exception):
    """Base of every error robot-app raises on purpose."""


class ConfigError(RobotAppError):
    """A configuration value, argument or input file is unusable."""


class GarmentError(ConfigError):
    """A garment outline (catalogue parameters or a user's file) is unusable."""


class CameraError(RobotAppError):
    """The camera could not be opened, or a frame did not arrive."""


class ArmError(RobotAppError):
    """The arm could not be reached, stopped, or a motion failed."""


class SafetyError(ArmError):
    """A motion was refused or aborted because it would be unsafe."""


class ForceLimitError(SafetyError):
    """The measured force passed the hard limit during a motion: something was hit.

    Unlike a refused plan, this ends the trial: another press planned from the
    image taken before the collision is not safe.
    """


class JobInterrupted(BaseException):
    """Ctrl-C or SIGTERM stopped a resumable job (data generation, an evaluation, training).

    What the job wrote stays; the message says how to resume. ``exit_code`` is the shell's 128 + the signal.
    """

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class TrialInterrupted(BaseException):
    """SIGTERM (timeout, systemd, docker stop) asked the trial to stop; raised from the signal handler.

    A BaseException, as KeyboardInterrupt is, not a RobotAppError: the handler raises it wherever the trial
    is, and library code that catches ``Exception`` (rerun's logging calls turn any into a warning) would
    otherwise swallow it and the trial would run on after the stop was asked.
    """


class CalibrationError(RobotAppError):
    """A calibration is missing, corrupt, or belongs to other hardware."""


class PolicyError(RobotAppError):
    """A policy could not be loaded or could not produce an action."""
