"""A recording cut short by a kill (no footer) made whole again from the chunks it holds.

The logger flushes after every step, so a SIGKILL loses at most the step in
progress; what is on disk streams, but ``rerun rrd verify`` fails on the
missing footer. ``rerun rrd merge`` rewrites the readable chunks into a
complete file; the original is kept beside it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from drivers.errors import ConfigError


def rerun_executable() -> str:
    """The rerun CLI: beside this interpreter (an unactivated virtual environment), else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise ConfigError("the Rerun viewer (`rerun`) was not found beside Python or on PATH; it comes with rerun-sdk")
    return found


def recording_is_complete(path: Path) -> bool:
    result = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True)
    return result.returncode == 0


def repair_recording(path: Path) -> Path | None:
    """Rewrite an incomplete ``path`` in place; returns where the original was kept (None: nothing to do)."""
    path = Path(path)
    if recording_is_complete(path):
        return None
    kept = path.with_name(path.stem + ".incomplete.rrd")
    tmp = path.with_name(path.stem + ".repairing.rrd")
    result = subprocess.run([rerun_executable(), "rrd", "merge", str(path), "-o", str(tmp)], capture_output=True,
                            text=True)
    if result.returncode != 0 or not recording_is_complete(tmp):
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"{path} is damaged beyond repair ({result.stderr.strip().splitlines()[-1:]}); "
                          "its trial.jsonl still holds every finished step")
    path.replace(kept)
    tmp.replace(path)
    return kept
