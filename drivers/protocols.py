"""The hardware contracts every camera and arm driver implements.

The trial runner only ever sees these: a simulated cell and the real one
are interchangeable above this line.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from drivers.types import CameraIntrinsics, Frame, PullCommand, PullResult


@runtime_checkable
class Camera(Protocol):
    serial: str

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def capture(self) -> Frame:
        """One aligned colour + depth frame; raises CameraError on time-out."""
        ...

    @property
    def intrinsics(self) -> CameraIntrinsics: ...


@runtime_checkable
class Arm(Protocol):
    identity: str  # e.g. "ur5e:192.168.1.10" or "sim"

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def tcp_pose(self) -> np.ndarray:
        """T_base_tcp, 4x4 in metres."""
        ...

    def pull(self, command: PullCommand) -> PullResult:
        """Press at the start, slide while holding the force, lift.

        Raises SafetyError before any motion for a refused target and
        ArmError when a fault stops the motion (the tip is lifted first).
        """
        ...

    def move_clear(self) -> None:
        """Move to a pose that keeps the arm out of the camera's view."""
        ...


class ConnectedInWith:
    """``with driver:`` connects on entry and disconnects on exit."""

    def connect(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def disconnect(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()
