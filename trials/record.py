"""The trial record: JSON lines, one per step, flushed as each step ends.

Line kinds: ``{"kind": "start", ...}`` once, ``{"kind": "step", ...}`` per
observation (step 0 is the initial state), and ``{"kind": "end", ...}``
with the stop reason; a trial killed before its end line is read back as
interrupted.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.errors import ConfigError

RECORD_NAME = "trial.jsonl"
RECORDING_NAME = "trial.rrd"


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

    @property
    def interrupted(self) -> bool:
        return self.end is None or self.end.get("stop_reason") == "interrupted"

    @property
    def stop_reason(self) -> str:
        return "interrupted" if self.end is None else str(self.end.get("stop_reason"))


def read_record(folder: Path) -> TrialSummary:
    path = Path(folder) / RECORD_NAME
    if not path.exists():
        raise ConfigError(f"{folder} holds no trial record ({RECORD_NAME}); pass the folder a trial wrote")
    start: dict = {}
    steps: list[dict] = []
    end: dict | None = None
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            # A line cut short by a crash: everything before it stands.
            if number == len(path.read_text(encoding="utf-8").splitlines()):
                break
            raise ConfigError(f"{path}: line {number} is not JSON; the record is damaged") from None
        kind = entry.get("kind")
        if kind == "start":
            start = entry
        elif kind == "step":
            steps.append(entry)
        elif kind == "end":
            end = entry
    return TrialSummary(start, steps, end)
