"""Rerun logging of a trial: one ``.rrd`` per trial, a timeline per step.

Entities:
  camera/rgb, camera/depth, camera/mask          what the camera saw
  camera/rgb/field, camera/rgb/top5, camera/rgb/chosen   the action field and picks
  policy/score, policy/angle, policy/distance    the policy's maps (colour-mapped)
  metrics/coverage                               coverage after each step
  metrics/iou, camera/rgb/target                 alignment: IoU with the target, the target's outline
  arm/force_n, arm/tcp_z_m                       during each pull (timeline pull_time)
  arm/tcp_path                                   the TCP's path in the base frame
  timings/<stage>_ms                             capture, segment, policy, execute
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from drivers.types import Frame, PullAction, PullResult
from policies.base import ActionField

FIELD_STRIDE_PX = 24  # one arrow per this many pixels of the action field


def _colour_map(values: np.ndarray, mask: np.ndarray, lo: float, hi: float, cmap: int) -> np.ndarray:
    scaled = np.clip((values - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = cv2.cvtColor(cv2.applyColorMap((scaled * 255).astype(np.uint8), cmap), cv2.COLOR_BGR2RGB)
    rgb[~mask] = (rgb[~mask] * 0.25).astype(np.uint8)
    return rgb


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/rgb", name="camera + actions"),
                rrb.Spatial2DView(origin="camera/depth", name="depth"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="policy/score", name="score"),
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="policy/angle", name="angle"),
                    rrb.Spatial2DView(origin="policy/distance", name="distance"),
                ),
                rrb.Spatial2DView(origin="camera/mask", name="mask"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics", name="coverage, IoU"),
                rrb.TimeSeriesView(origin="arm/force_n", name="press force (N)"),
                rrb.TimeSeriesView(origin="timings", name="timings (ms)"),
            ),
        ),
        collapse_panels=False,
    )


class TrialLogger:
    def __init__(self, path: Path, trial_id: str) -> None:
        self.path = Path(path)
        self.rec = rr.RecordingStream("robot-app-trial", recording_id=trial_id)
        self.rec.save(str(self.path))
        self.rec.send_blueprint(blueprint())
        self.rec.log("camera/mask", rr.AnnotationContext([(0, "table", (0, 0, 0)), (1, "garment", (255, 160, 0))]), static=True)

    def observation(self, step: int, frame: Frame, mask: np.ndarray, coverage: float, timings_ms: dict[str, float]) -> None:
        rec = self.rec
        rec.set_time("step", sequence=step)
        rec.log("camera/rgb", rr.Image(frame.rgb))
        rec.log("camera/depth", rr.DepthImage(frame.depth_m, meter=1.0))
        rec.log("camera/mask", rr.SegmentationImage(mask.astype(np.uint8)))
        rec.log("metrics/coverage", rr.Scalars(coverage))
        for stage, ms in timings_ms.items():
            rec.log(f"timings/{stage}_ms", rr.Scalars(ms))

    def alignment(self, step: int, target_mask: np.ndarray, iou: float) -> None:
        """The target's outline over the image (once: it does not move) and the IoU with it."""
        rec = self.rec
        if not getattr(self, "_target_logged", False):
            contours, _ = cv2.findContours(target_mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            strips = [np.vstack([c[:, 0, :], c[:1, 0, :]]).astype(np.float32) for c in contours]
            rec.log("camera/rgb/target", rr.LineStrips2D(strips, colors=(60, 255, 120), radii=1.0), static=True)
            self._target_logged = True
        rec.set_time("step", sequence=step)
        rec.log("metrics/iou", rr.Scalars(iou))

    def decision(self, step: int, fld: ActionField | None, mask: np.ndarray, candidates: list[PullAction], chosen: PullAction | None) -> None:
        rec = self.rec
        rec.set_time("step", sequence=step)
        if fld is not None:
            garment = fld.score[mask]
            lo, hi = (float(garment.min()), float(garment.max())) if garment.size else (0.0, 1.0)
            rec.log("policy/score", rr.Image(_colour_map(fld.score, mask, lo, hi, cv2.COLORMAP_INFERNO)))
            rec.log("policy/angle", rr.Image(_colour_map((fld.theta_rad + np.pi) % (2 * np.pi), mask, 0, 2 * np.pi, cv2.COLORMAP_HSV)))
            rec.log("policy/distance", rr.Image(_colour_map(fld.distance_px, mask, 0, float(fld.distance_px.max()), cv2.COLORMAP_VIRIDIS)))
            rows, cols = np.mgrid[FIELD_STRIDE_PX // 2 : mask.shape[0] : FIELD_STRIDE_PX, FIELD_STRIDE_PX // 2 : mask.shape[1] : FIELD_STRIDE_PX]
            keep = mask[rows, cols]
            r, c = rows[keep], cols[keep]
            vec = np.stack([np.cos(fld.theta_rad[r, c]), np.sin(fld.theta_rad[r, c])], 1) * fld.distance_px[r, c, None]
            rec.log("camera/rgb/field", rr.Arrows2D(origins=np.stack([c, r], 1), vectors=vec, colors=(255, 255, 255), radii=0.6))
        if candidates:
            origins = np.array([[a.x_px, a.y_px] for a in candidates])
            vectors = np.array([np.subtract(a.end_px, (a.x_px, a.y_px)) for a in candidates])
            labels = [f"#{i + 1} {a.score:.3f}" for i, a in enumerate(candidates)]
            rec.log("camera/rgb/top5", rr.Arrows2D(origins=origins, vectors=vectors, colors=(80, 160, 255), labels=labels, radii=1.2))
        if chosen is not None:
            rec.log(
                "camera/rgb/chosen",
                rr.Arrows2D(origins=[[chosen.x_px, chosen.y_px]], vectors=[np.subtract(chosen.end_px, (chosen.x_px, chosen.y_px))], colors=(255, 40, 40), radii=2.5),
            )

    def pull(self, step: int, result: PullResult) -> None:
        rec = self.rec
        if result.time_s.size == 0:
            return
        t0 = float(result.time_s[0])
        for t, f, z in zip(result.time_s, result.force_n, result.tcp_xyz[:, 2]):
            rec.set_time("step", sequence=step)
            rec.set_time("pull_time", duration=float(t - t0))
            rec.log("arm/force_n", rr.Scalars(float(f)))
            rec.log("arm/tcp_z_m", rr.Scalars(float(z)))
        rec.reset_time()
        rec.set_time("step", sequence=step)
        rec.log("arm/tcp_path", rr.LineStrips3D([result.tcp_xyz]))

    def note(self, step: int, text: str) -> None:
        self.rec.set_time("step", sequence=step)
        self.rec.log("log", rr.TextLog(text))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


class NullLogger:
    """TrialLogger's interface, logging nothing (runs without a Rerun recording)."""

    def observation(self, *args: object) -> None: ...

    def alignment(self, *args: object) -> None: ...

    def decision(self, *args: object) -> None: ...

    def pull(self, *args: object) -> None: ...

    def note(self, *args: object) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...
