"""The trial record: JSON lines, one per step, flushed as each step ends.

Line kinds: ``{"kind": "start", ...}`` once, ``{"kind": "step", ...}`` per
observation (step 0 is the initial state), and ``{"kind": "end", ...}``
with the stop reason; a trial killed before its end line is read back as
interrupted.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.errors import ConfigError

RECORD_NAME = "trial.jsonl"
RECORDING_NAME = "trial.rrd"
# How the runner's end line names a trial that a fault or an interruption ended (trials/runner.py).
FAILED_STOP_PREFIXES = ("policy error:", "segmentation error:", "force limit:", "interrupted", "error:", "aborted:")


class TrialRecordWriter:
    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / RECORD_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("a", encoding="utf-8")

    def write(self, kind: str, **fields: Any) -> None:
        self._fh.write(json.dumps({"kind": kind, **fields}, default=_jsonable) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())  # a crash right after loses nothing written

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value)}")


@dataclass
class TrialSummary:
    start: dict
    steps: list[dict]
    end: dict | None
    # Lines that could not be read: (line number, why); the rest of the record stands.
    skipped: list[tuple[int, str]] = field(default_factory=list)

    @property
    def interrupted(self) -> bool:
        return self.end is None or str(self.end.get("stop_reason", "")).startswith("interrupted")

    @property
    def finished(self) -> bool:
        """Ended by its stop rule (or with nothing left to try), not by a fault or an interruption."""
        return self.end is not None and not str(self.end.get("stop_reason", "")).startswith(FAILED_STOP_PREFIXES)

    @property
    def stop_reason(self) -> str:
        return "interrupted" if self.end is None else str(self.end.get("stop_reason"))


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def read_record(folder: Path) -> TrialSummary:
    """Every valid line of a trial record; a damaged or foreign line is skipped and named, never fatal.

    A record holds one trial: a second ``start`` line (an old record appended to)
    is reported, and only the last trial is returned.
    """
    path = Path(folder) / RECORD_NAME
    if Path(folder).is_file():
        raise ConfigError(f"{folder} is a file; pass the trial's folder (it holds {RECORD_NAME})")
    if not path.exists():
        raise ConfigError(f"{folder} holds no trial record ({RECORD_NAME}); pass the folder a trial wrote")
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(f"{path} could not be read ({exc.strerror})") from None
    start: dict = {}
    steps: list[dict] = []
    end: dict | None = None
    skipped: list[tuple[int, str]] = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            skipped.append((number, "not JSON (cut short or damaged)"))
            continue
        if not isinstance(entry, dict):
            skipped.append((number, "not a record entry"))
            continue
        kind = entry.get("kind")
        if kind == "start":
            if start:
                skipped.append((number, "a second trial's start: the lines before it belong to an earlier trial"))
                steps, end = [], None
            start = entry
        elif kind == "step":
            if not isinstance(entry.get("step"), int) or isinstance(entry.get("step"), bool) or not _number(entry.get("coverage")):
                skipped.append((number, "a step without a step number or a finite coverage"))
                continue
            if not isinstance(entry.get("timings_ms", {}), dict):
                entry["timings_ms"] = {}
            steps.append(entry)
        elif kind == "end":
            end = entry
        elif kind not in ("refusal", "repeat", "force_limit"):
            skipped.append((number, f"unknown kind {kind!r}"))
    return TrialSummary(start, steps, end, skipped)
