"""What a trial checks before it starts and how it stops when asked to: the trial folder, SIGTERM."""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator
from pathlib import Path

from drivers.errors import ConfigError, TrialInterrupted
from trials.record import RECORD_NAME, RECORDING_NAME


def check_trial_folder(folder: Path, overwrite: bool) -> None:
    """Refuse a folder that holds another trial (unless ``overwrite``), a file, or a place that cannot be written.

    With ``overwrite`` the old record and recording are removed first, so one folder never mixes two trials.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"--out {folder} is a file, not a folder; give a folder for the trial's record")
    previous = [folder / name for name in (RECORD_NAME, RECORDING_NAME) if (folder / name).exists()]
    if previous and not overwrite:
        raise ConfigError(f"--out {folder} already holds a trial ({previous[0].name}); choose another folder, "
                          "or pass --overwrite to replace it")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write_test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"cannot write the trial record to {folder} ({exc.strerror}); choose a writable --out") from None
    for path in previous:
        path.unlink()


@contextlib.contextmanager
def sigterm_raises(error: type[BaseException] = TrialInterrupted) -> Iterator[None]:
    """While inside, SIGTERM (timeout, systemd, docker stop) raises ``error`` where the program is.

    For a trial (TrialInterrupted) the runner then takes the same safe-state path as for any error: force
    mode off, tip straight up, clear pose, the record's end line.
    """
    def handler(signum: int, frame: object) -> None:
        raise error(f"{signal.Signals(signum).name} (pid {os.getpid()})")

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
