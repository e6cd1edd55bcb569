"""Intel RealSense camera (pyrealsense2): a device, or a recording played back.

Colour and depth streams are configured together; depth is aligned to
colour with ``rs.align`` and returned in metres using the device's depth
scale; the colour intrinsics and distortion go into every ``Frame``.
Every wait has a time-out that becomes a CameraError. Recorded files:
``.db3`` (ROS 2 bag, what current librealsense writes) and ``.bag`` (ROS 1,
older versions) are opened the same way; in playback a frameset is used
only when its colour and depth were taken within half a frame period.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.protocols import ConnectedInWith
from drivers.errors import CameraError
from drivers.types import CameraIntrinsics, Frame

RECORDING_SUFFIXES = (".db3", ".bag")


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # libusb missing, or the wheel is absent
        raise CameraError(
            f"pyrealsense2 could not be loaded ({exc}); install it with the project and Debian's libusb-1.0-0"
        ) from None
    return rs


@dataclass(frozen=True)
class RealSenseConfig:
    serial: str | None = None  # None: the only connected device
    width: int = 640
    height: int = 480
    fps: int = 30
    warmup_frames: int = 15  # auto-exposure settles over the first frames
    timeout_ms: int = 2000
    connect_retries: int = 3
    retry_delay_s: float = 1.0
    playback_file: Path | None = None


def list_devices() -> list[dict[str, str]]:
    rs = _rs()
    out = []
    for dev in rs.context().query_devices():
        info = {}
        for key, field in (("name", rs.camera_info.name), ("serial", rs.camera_info.serial_number),
                           ("firmware", rs.camera_info.firmware_version), ("usb", rs.camera_info.usb_type_descriptor)):
            info[key] = dev.get_info(field) if dev.supports(field) else ""
        out.append(info)
    return out


def hardware_reset(serial: str) -> None:
    """Reset the one device with this serial (never every camera on the bus)."""
    rs = _rs()
    for dev in rs.context().query_devices():
        if dev.get_info(rs.camera_info.serial_number) == serial:
            dev.hardware_reset()
            return
    raise CameraError(f"no RealSense with serial {serial} is connected; `robot-app camera list` shows what is")


def record_to_file(out: Path, seconds: float, serial: str | None = None, width: int = 640, height: int = 480,
                   fps: int = 30) -> int:
    """Record colour and depth from a device to ``out`` (a ROS 2 bag, .db3) for ``seconds``; returns the framesets."""
    rs = _rs()
    cfg = rs.config()
    if serial:
        cfg.enable_device(serial)
    cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    cfg.enable_record_to_file(str(out))
    pipeline = rs.pipeline()
    try:
        pipeline.start(cfg)
    except RuntimeError as exc:
        raise CameraError(f"could not start the camera ({exc}); `robot-app camera list` shows what is connected") from None
    t_end = time.time() + seconds
    n = 0
    try:
        while time.time() < t_end:
            pipeline.wait_for_frames(2000)
            n += 1
    finally:
        pipeline.stop()
    return n


class RealSenseCamera(ConnectedInWith):
    def __init__(self, config: RealSenseConfig = RealSenseConfig(), sleep=time.sleep) -> None:
        self.config = config
        self.serial = config.serial or ""
        self._pipeline = None
        self._align = None
        self._depth_scale = 0.001
        self._intrinsics: CameraIntrinsics | None = None
        self._sleep = sleep

    # --- connection -----------------------------------------------------------------
    def connect(self) -> None:
        if self._pipeline is not None:
            return
        rs = _rs()
        cfg = rs.config()
        c = self.config
        if c.playback_file is not None:
            path = Path(c.playback_file)
            if not path.exists():
                raise CameraError(f"recording {path} does not exist")
            if path.suffix not in RECORDING_SUFFIXES:
                raise CameraError(f"recording {path} is not a RealSense recording (.db3 or .bag)")
            cfg.enable_device_from_file(str(path), repeat_playback=False)
        else:
            serial = c.serial or self._only_device(rs)
            self.serial = serial
            cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
            cfg.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        pipeline = rs.pipeline()
        if c.playback_file is not None:
            self._play_every_frame(rs, pipeline, cfg)
        profile = self._start(pipeline, cfg)
        device = profile.get_device()
        streams = {str(s.stream_type()) for s in profile.get_streams()}
        if "stream.depth" not in streams or "stream.color" not in streams:
            pipeline.stop()
            what = "recording" if c.playback_file else "device"
            raise CameraError(f"the {what} has no {'depth' if 'stream.depth' not in streams else 'colour'} stream; "
                              "record colour and depth together")
        self.serial = device.get_info(rs.camera_info.serial_number) if device.supports(rs.camera_info.serial_number) else self.serial
        self._depth_scale = float(device.first_depth_sensor().get_depth_scale())
        colour = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._intrinsics = CameraIntrinsics(colour.width, colour.height, colour.fx, colour.fy, colour.ppx, colour.ppy,
                                            tuple(float(v) for v in colour.coeffs))
        self._align = rs.align(rs.stream.color)
        self._pipeline = pipeline
        if c.playback_file is None:
            for _ in range(c.warmup_frames):
                self._wait()

    def _only_device(self, rs) -> str:
        devices = list_devices()
        if not devices:
            raise CameraError("no RealSense camera is connected; check the USB 3 cable (or pass a recording)")
        if len(devices) > 1:
            raise CameraError(f"{len(devices)} RealSense cameras are connected ({', '.join(d['serial'] for d in devices)}); "
                              "choose one with --serial")
        return devices[0]["serial"]

    def _play_every_frame(self, rs, pipeline, cfg) -> None:
        """Make the playback wait for each frame to be taken, before it starts.

        Set after `pipeline.start`, real time would run for as long as the caller takes to get there: on a loaded
        machine a short recording plays out and its frames are gone. The pipeline starts the device resolved here.
        """
        try:
            device = cfg.resolve(rs.pipeline_wrapper(pipeline)).get_device()
        except RuntimeError as exc:
            raise CameraError(f"recording {self.config.playback_file} could not be read ({exc}); "
                              "it may be truncated or corrupt") from None
        device.as_playback().set_real_time(False)

    def _start(self, pipeline, cfg):
        last: Exception | None = None
        attempts = 1 if self.config.playback_file is not None else self.config.connect_retries
        for attempt in range(attempts):
            try:
                return pipeline.start(cfg)
            except RuntimeError as exc:
                last = exc
                if attempt + 1 < attempts:
                    self._sleep(self.config.retry_delay_s)
        if self.config.playback_file is not None:
            raise CameraError(f"recording {self.config.playback_file} could not be read ({last}); it may be truncated or corrupt")
        raise CameraError(f"the RealSense {self.serial or ''} could not be started after {attempts} tries ({last}); "
                          "replug it, or reset it with `robot-app camera reset --serial ...`")

    def disconnect(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None

    # --- frames -----------------------------------------------------------------------
    @property
    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            raise CameraError("the camera is not connected")
        return self._intrinsics

    @property
    def depth_scale_m(self) -> float:
        return self._depth_scale

    def _wait(self):
        try:
            return self._pipeline.wait_for_frames(self.config.timeout_ms)
        except RuntimeError as exc:
            source = f"recording {self.config.playback_file} (at its end?)" if self.config.playback_file else f"camera {self.serial}"
            raise CameraError(f"no frame from the {source} within {self.config.timeout_ms} ms ({exc})") from None

    def capture(self) -> Frame:
        self.connect()
        for _ in range(10):  # skip framesets whose colour and depth do not belong together
            frames = self._align.process(self._wait())
            colour, depth = frames.get_color_frame(), frames.get_depth_frame()
            if not colour or not depth:
                continue
            if self.config.playback_file is not None and not _same_instant(colour, depth):
                continue
            rgb = np.asanyarray(colour.get_data()).copy()
            if rgb.ndim == 3 and rgb.shape[2] == 3 and str(colour.get_profile().format()) == "format.bgr8":
                rgb = rgb[:, :, ::-1].copy()
            depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * self._depth_scale
            return Frame(rgb, depth_m, self.intrinsics, float(colour.get_timestamp()) / 1000.0,
                         int(colour.get_frame_number()), self.serial)
        raise CameraError("colour and depth frames never matched in 10 framesets; the recording may be damaged")


def _same_instant(colour, depth) -> bool:
    """Whether a played-back colour and depth frame were taken together: less than half a frame period apart
    (the rule librealsense's syncer matches by; a neighbouring frame is a whole period away).

    Not by frame number: a camera counts its colour and depth frames separately.
    """
    period_ms = 1000.0 / max(1, colour.get_profile().fps())
    return abs(colour.get_timestamp() - depth.get_timestamp()) < 0.5 * period_ms
