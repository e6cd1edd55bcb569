"""Write a real librealsense recording from simulated frames.

A ``pyrealsense2.software_device`` with a depth and a colour sensor gets the
frames pushed in, and ``rs.recorder`` writes them to a ``.db3`` file that
the RealSense driver then plays back like any camera's recording. Depth
can be written at a lower resolution than colour (same field of view), so
that the driver's alignment has real work to do.
"""

from __future__ import annotations

import sqlite3
import time
from contextlib import closing
from pathlib import Path

import numpy as np

from drivers.errors import CameraError
from drivers.types import CameraIntrinsics, Frame

DEPTH_UNITS_M = 0.001


def _intrinsics(rs, intr: CameraIntrinsics):
    out = rs.intrinsics()
    out.width, out.height = intr.width, intr.height
    out.fx, out.fy, out.ppx, out.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    out.model = rs.distortion.brown_conrady
    out.coeffs = list(intr.distortion)
    return out


def write_recording(
    path: Path,
    frames: list[Frame],
    serial: str = "SIM00001",
    depth_scale: int = 1,
    include_depth: bool = True,
    depth_number_offset: int = 0,
) -> Path:
    """Record ``frames`` (colour + depth) to ``path`` (.db3); depth downsampled by ``depth_scale``.

    ``depth_number_offset`` numbers the depth frames apart from the colour ones, as a real camera does.

    The recorder writes from its own thread; sensors stopped before it has written every frame (a loaded
    machine) may leave the file short, so the file is read back and written again, given more time, until it
    holds every frame.
    """
    path = Path(path)
    streams = 2 if include_depth else 1
    for settle_s in (0.1, 0.5, 2.0):
        _record_once(path, frames, serial, depth_scale, include_depth, depth_number_offset, settle_s)
        counts = recorded_image_frames(path)
        if counts == [len(frames)] * streams:
            return path
    raise CameraError(f"{path} holds {counts} image frames per stream, not {len(frames)}, "
                       "after three tries; the machine may be too loaded to record")


def recorded_image_frames(path: Path) -> list[int]:
    """How many image frames each stream of a ROS 2 bag (.db3) holds, read from its sqlite tables."""
    with closing(sqlite3.connect(path)) as db:
        rows = db.execute("SELECT t.name, COUNT(*) FROM messages m JOIN topics t ON m.topic_id = t.id "
                          "WHERE t.name LIKE '%/image/data%' GROUP BY t.name ORDER BY t.name").fetchall()
    return [count for _, count in rows]


def _record_once(path: Path, frames: list[Frame], serial: str, depth_scale: int, include_depth: bool,
                 depth_number_offset: int, settle_s: float) -> None:
    import pyrealsense2 as rs

    path.unlink(missing_ok=True)
    first = frames[0]
    colour_intr = first.intrinsics
    dw, dh = colour_intr.width // depth_scale, colour_intr.height // depth_scale
    depth_intr = colour_intr.scaled(dw, dh)

    device = rs.software_device()
    device.register_info(rs.camera_info.serial_number, serial)
    device.register_info(rs.camera_info.name, "robot-app simulated D435")
    colour_sensor = device.add_sensor("RGB Camera")
    colour_stream = rs.video_stream()
    colour_stream.type, colour_stream.index, colour_stream.uid = rs.stream.color, 0, 1
    colour_stream.width, colour_stream.height, colour_stream.fps = colour_intr.width, colour_intr.height, 30
    colour_stream.bpp, colour_stream.fmt = 3, rs.format.rgb8
    colour_stream.intrinsics = _intrinsics(rs, colour_intr)
    colour_profile = colour_sensor.add_video_stream(colour_stream)
    sensors = [(colour_sensor, colour_profile, "colour")]
    if include_depth:
        depth_sensor = device.add_sensor("Stereo Module")
        depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        depth_stream = rs.video_stream()
        depth_stream.type, depth_stream.index, depth_stream.uid = rs.stream.depth, 0, 0
        depth_stream.width, depth_stream.height, depth_stream.fps = dw, dh, 30
        depth_stream.bpp, depth_stream.fmt = 2, rs.format.z16
        depth_stream.intrinsics = _intrinsics(rs, depth_intr)
        depth_profile = depth_sensor.add_video_stream(depth_stream)
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        extrinsics.translation = [0.0, 0.0, 0.0]
        depth_profile.register_extrinsics_to(colour_profile, extrinsics)
        sensors.append((depth_sensor, depth_profile, "depth"))

    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(len(frames) * 2 + 4)
    for sensor, profile, _ in sensors:
        sensor.open(profile)
        sensor.start(queue)
    for number, frame in enumerate(frames):
        z16 = np.clip(np.round(frame.depth_m / DEPTH_UNITS_M), 0, 65535).astype(np.uint16)
        if depth_scale > 1:
            z16 = z16[depth_scale // 2 :: depth_scale, depth_scale // 2 :: depth_scale][:dh, :dw]
        for sensor, profile, kind in sensors:
            pixels = np.ascontiguousarray(frame.rgb if kind == "colour" else z16)
            sw = rs.software_video_frame()
            sw.pixels = pixels
            sw.bpp = 3 if kind == "colour" else 2
            sw.stride = pixels.shape[1] * sw.bpp
            sw.timestamp = number * 1000.0 / 30.0
            sw.domain = rs.timestamp_domain.hardware_clock
            sw.frame_number = number + (depth_number_offset if kind == "depth" else 0)
            sw.profile = profile.as_video_stream_profile()
            if kind == "depth":
                sw.depth_units = DEPTH_UNITS_M
            sensor.on_video_frame(sw)
    time.sleep(settle_s)  # the recorder writes from its own thread
    for sensor, _, _ in sensors:
        sensor.stop()
        sensor.close()
    del recorder  # closing the recorder finalises the file
