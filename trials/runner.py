"""The trial runner: capture, segment, measure, decide, map, check, pull, repeat.

It talks only to the ``drivers`` contracts, a ``Policy`` and a
``TableMapper``; it cannot tell the simulated cell from the real one.
Smoothing measures coverage; alignment (a target mask given) measures IoU
with the target too, and stops on it.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration.table_mapping import TableMapper
from drivers.errors import CalibrationError, ForceLimitError, PolicyError, RobotAppError, SafetyError, TrialInterrupted
from drivers.protocols import Arm, Camera
from drivers.types import DEFAULT_PRESS_FORCE_N, Frame, PullAction, PullCommand
from policies.base import Policy, PolicyDecision, tell_table
from policies.targets import iou
from trials.coverage import mask_coverage
from trials.record import RECORDING_NAME, TrialRecordWriter
from trials.rerun_log import NullLogger, TrialLogger
from trials.segmentation import Segmentation, SegmentationError
from trials.stopping import StopRule


@dataclass(frozen=True)
class TrialConfig:
    press_force_n: float = DEFAULT_PRESS_FORCE_N
    # Ranked alternatives asked of the policy: refused ones (off the garment,
    # outside the workspace, unreachable) fall through to the next.
    candidates: int = 20
    dry_run: bool = False
    stop: StopRule = StopRule()
    # The Rerun recording (images of every step, ~2 MB each); evaluation runs
    # of hundreds of trials keep only the JSON record.
    rerun: bool = True
    # A pull that gained less than repeat_min_gain is not tried again within
    # repeat_radius_px (camera pixels) of its start while another candidate
    # remains: a policy that sees a nearly unchanged image would otherwise
    # repeat it (in evaluations without the rule, 94 % of the action field's
    # pulls started within 40 px of the one before). 0 turns the rule off.
    repeat_radius_px: float = 32.0
    repeat_min_gain: float = 0.01
    # After a force-limit abort: False ends the trial; True observes again and goes on from the new image.
    reobserve_after_force_limit: bool = False


@dataclass
class TrialResult:
    folder: Path
    coverages: list[float]
    stop_reason: str
    actions: int
    timings_ms: list[dict[str, float]] = field(default_factory=list)
    ious: list[float] = field(default_factory=list)  # alignment only: IoU with the target after each step


Segmenter = Callable[[Frame], Segmentation]


class TrialRunner:
    def __init__(
        self,
        camera: Camera,
        arm: Arm,
        policy: Policy,
        segmenter: Segmenter,
        mapper: TableMapper,
        flat_area_m2: float,
        folder: Path,
        config: TrialConfig = TrialConfig(),
        metadata: dict | None = None,
        truth_coverage: Callable[[], float] | None = None,
        echo: Callable[[str], None] = lambda _: None,
        target_mask: np.ndarray | None = None,
    ) -> None:
        self.camera, self.arm, self.policy = camera, arm, policy
        self.segmenter, self.mapper = segmenter, mapper
        self.flat_area_m2 = flat_area_m2
        self.folder = Path(folder)
        self.config = config
        self.metadata = metadata or {}
        self.truth_coverage = truth_coverage
        self.echo = echo
        # Alignment: the garment's target in the camera image; the policy is told it once.
        self.target_mask = target_mask
        if target_mask is not None:
            if target_mask.shape != (camera.intrinsics.height, camera.intrinsics.width):
                raise ValueError(f"target mask {target_mask.shape} is not the camera's image size")
            set_target = getattr(policy, "set_target", None)
            if set_target is None:
                raise PolicyError(f"policy {policy.name} cannot align to a target; choose an alignment policy")
            set_target(target_mask)
        tell_table(policy, mapper.T_base_camera, mapper.plane)
        self._unproductive: list[tuple[float, float]] = []

    # --- one observation ---------------------------------------------------------
    def _observe(self) -> tuple[Frame, Segmentation, float, dict[str, float]]:
        t0 = time.perf_counter()
        frame = self.camera.capture()
        t1 = time.perf_counter()
        seg = self.segmenter(frame)
        t2 = time.perf_counter()
        cov = mask_coverage(seg.mask, self.flat_area_m2, frame.depth_m, frame.intrinsics)
        return frame, seg, cov, {"capture": (t1 - t0) * 1e3, "segment": (t2 - t1) * 1e3}

    # --- choosing an executable action ---------------------------------------------
    def _refuse(self, step: int, action: PullAction, why: str) -> None:
        text = f"refused ({action.x_px:.0f}, {action.y_px:.0f}): {why}"
        self._log.note(step, text)
        self._record.write("refusal", step=step, text=text)

    def _ranked(self, decision: PolicyDecision, step: int) -> list[PullAction]:
        """The policy's candidates, those repeating a pull that gained nothing moved last, unless the policy
        ranks them by what each did when tried (the oracle): moving its best would execute a worse pull."""
        candidates = list(decision.candidates or [decision.action])
        r = self.config.repeat_radius_px
        if r <= 0 or not self._unproductive or getattr(self.policy, "ranks_by_outcome", False):
            return candidates

        def repeats(a: PullAction) -> bool:
            return any(np.hypot(a.x_px - x, a.y_px - y) < r for x, y in self._unproductive)

        repeating = [repeats(a) for a in candidates]
        if any(repeating):
            text = (f"{sum(repeating)} of {len(candidates)} candidates start within {r:.0f} px of a pull "
                    f"that gained under {self.config.repeat_min_gain:.3f}: tried last")
            self._log.note(step, text)
            self._record.write("repeat", step=step, text=text)
        return ([a for a, rep in zip(candidates, repeating) if not rep]
                + [a for a, rep in zip(candidates, repeating) if rep])

    def _executable(self, decision: PolicyDecision, mask: np.ndarray, step: int) -> Iterator[tuple[PullAction, PullCommand]]:
        """Candidates, best first, that start on the garment and map onto the table."""
        h, w = mask.shape
        for action in self._ranked(decision, step):
            col, row = int(round(action.x_px)), int(round(action.y_px))
            if not (0 <= row < h and 0 <= col < w) or not mask[row, col]:
                self._refuse(step, action, "starts off the garment")
                continue
            try:
                yield action, self.mapper.to_command(action, self.config.press_force_n)
            except CalibrationError as exc:
                self._refuse(step, action, str(exc))

    def _execute(self, decision: PolicyDecision, mask: np.ndarray, step: int, log: TrialLogger) -> tuple | None:
        """Pull with the first candidate the arm accepts; refusals are logged."""
        for action, command in self._executable(decision, mask, step):
            if self.config.dry_run:
                return action, command, None
            try:
                result = self.arm.pull(command)
            except ForceLimitError:
                raise  # something was hit: never press again from the image taken before it
            except SafetyError as exc:
                self._refuse(step, action, str(exc))
                continue
            log.pull(step, result)
            return action, command, result
        return None

    # --- the trial -------------------------------------------------------------------
    def run(self) -> TrialResult:
        self.folder.mkdir(parents=True, exist_ok=True)
        trial_id = uuid.uuid4().hex[:12]
        record = TrialRecordWriter(self.folder)
        log = TrialLogger(self.folder / RECORDING_NAME, trial_id) if self.config.rerun else NullLogger()
        self._record, self._log = record, log
        record.write(
            "start", trial_id=trial_id, policy=self.policy.name, camera=self.camera.serial, arm=self.arm.identity,
            dry_run=self.config.dry_run, flat_area_m2=self.flat_area_m2, time=time.time(), **self.metadata,
        )
        coverages: list[float] = []
        ious: list[float] = []
        progress = ious if self.target_mask is not None else coverages  # what the stop rule watches
        timings: list[dict[str, float]] = []
        self._unproductive = []  # starts of this trial's pulls that gained too little
        actions = 0
        stop_reason = "interrupted"
        try:
            frame, seg, cov, t = self._observe()
            self._log_observation(record, log, 0, frame, seg, cov, t, None, None, self._append_iou(ious, seg.mask))
            coverages.append(cov)
            timings.append(t)
            self.echo(f"step  0  coverage {cov:.3f}" + (f"  IoU {ious[-1]:.3f}" if ious else ""))
            while (reason := self.config.stop.reason(progress, actions)) is None:
                step = actions + 1
                t0 = time.perf_counter()
                decision = self.policy.act(frame, seg.mask, k=self.config.candidates)
                policy_ms = (time.perf_counter() - t0) * 1e3
                log.decision(step, decision.field, seg.mask, decision.candidates[:5], None)
                t1 = time.perf_counter()
                try:
                    executed = self._execute(decision, seg.mask, step, log)
                except ForceLimitError as exc:
                    if not self.config.reobserve_after_force_limit:
                        raise
                    self._record.write("force_limit", step=step, text=str(exc))
                    self._log.note(step, f"force limit: {exc}; observing again")
                    frame, seg, cov, t = self._observe()
                    continue
                if executed is None:
                    reason = "no executable action: every candidate was refused"
                    break
                execute_ms = (time.perf_counter() - t1) * 1e3
                actions += 1
                frame, seg, cov, t = self._observe()
                t.update(policy=policy_ms, execute=execute_ms)
                coverages.append(cov)
                alignment = self._append_iou(ious, seg.mask)
                timings.append(t)
                if progress[-1] - progress[-2] < self.config.repeat_min_gain:
                    self._unproductive.append((executed[0].x_px, executed[0].y_px))
                log.decision(step, None, seg.mask, [], executed[0])
                self._log_observation(record, log, step, frame, seg, cov, t, executed[0], executed, alignment)
                aligned = f"  IoU {ious[-1]:.3f} ({ious[-1] - ious[-2]:+.3f})" if ious else ""
                self.echo(
                    f"step {step:2d}  coverage {cov:.3f} ({cov - coverages[-2]:+.3f}){aligned}  "
                    f"policy {policy_ms:6.1f} ms  execute {execute_ms:7.1f} ms"
                )
            stop_reason = reason
        except PolicyError as exc:
            stop_reason = f"policy error: {exc}"
            raise
        except SegmentationError as exc:
            stop_reason = f"segmentation error: {exc}"
            raise
        except ForceLimitError as exc:
            stop_reason = f"force limit: {exc}"
            raise
        except TrialInterrupted as exc:
            stop_reason = f"interrupted: {exc}"
            raise
        except RobotAppError as exc:  # a driver fault: the record says which
            stop_reason = f"error: {exc}"
            raise
        except KeyboardInterrupt:
            stop_reason = "interrupted: Ctrl-C (SIGINT)"
            raise
        except BaseException as exc:  # SystemExit, or a bug: the arm still goes to its safe state
            stop_reason = f"aborted: {type(exc).__name__}: {exc}"
            raise
        finally:
            safe = self._safe_state(record)
            ends = {"ious": ious} if self.target_mask is not None else {}
            record.write("end", stop_reason=stop_reason, actions=actions, coverages=coverages, time=time.time(),
                         **ends, **safe)
            record.close()
            log.note(actions, f"stopped: {stop_reason}")
            log.close()
        return TrialResult(self.folder, coverages, stop_reason, actions, timings, ious)

    def _append_iou(self, ious: list[float], mask: np.ndarray) -> float | None:
        """Alignment: the IoU with the target, appended to ``ious`` and returned; None for smoothing."""
        if self.target_mask is None:
            return None
        ious.append(iou(mask, self.target_mask))
        return ious[-1]

    def _safe_state(self, record: TrialRecordWriter) -> dict:
        """Clear pose (force mode off and straight up first, in the driver), then disconnect.

        Never raises: a failure here is recorded, and the error that ended the
        trial (a protective stop, say) is the one the user sees.
        """
        out: dict = {"cleared": False}
        try:
            self.arm.move_clear()
            out["cleared"] = True
        except BaseException as exc:  # noqa: BLE001 - recorded, the original error propagates
            out["clear_error"] = f"{type(exc).__name__}: {exc}"
        try:
            out["tcp_z_m"] = float(self.arm.tcp_pose()[2, 3])
        except BaseException:  # noqa: BLE001 - a lost connection has no pose to give
            pass
        for device in (self.arm, self.camera):
            try:
                device.disconnect()
            except BaseException as exc:  # noqa: BLE001
                out.setdefault("disconnect_errors", []).append(f"{type(exc).__name__}: {exc}")
        safe_state = getattr(self.arm, "safe_state", None)
        if safe_state is not None:
            out["abort"] = safe_state
        return out

    def _log_observation(self, record, log, step, frame, seg, cov, timings, action, executed,
                         iou_now: float | None = None) -> None:
        log.observation(step, frame, seg.mask, cov, timings)
        entry: dict = {"step": step, "coverage": cov, "timings_ms": timings, "touches_border": seg.touches_border}
        if iou_now is not None:
            entry["iou"] = iou_now
            log.alignment(step, self.target_mask, iou_now)
        if self.truth_coverage is not None:
            entry["coverage_truth"] = self.truth_coverage()
        if seg.touches_border:
            log.note(step, "the garment touches the image border: coverage may be under-estimated")
        if executed is not None:
            action, command, result = executed
            entry["action"] = {"x_px": action.x_px, "y_px": action.y_px, "theta_rad": action.theta_rad,
                               "distance_px": action.distance_px, "score": action.score}
            entry["command"] = {"start_base": command.start_base, "direction_base": command.direction_base,
                                "distance_m": command.distance_m, "press_force_n": command.press_force_n}
            if result is not None:
                entry["pull"] = {"contact_made": result.contact_made, "completed": result.completed,
                                 "distance_slid_m": result.distance_slid_m, "max_force_n": result.max_force_n,
                                 "stop_reason": result.stop_reason}
        # The recording first: a kill between the two then leaves the record no step the recording lacks.
        log.flush()
        record.write("step", **entry)
