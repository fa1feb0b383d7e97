"""Write a RealSense recording of given depth frames without a camera: a pyrealsense2
``software_device`` with one depth sensor (z16, the depth unit, the intrinsics), recorded by
``rs.recorder``, fed frame by frame. librealsense >= 2.56 records ROS2 rosbag2 (``.db3``; it
refuses any other suffix: "Output file must have .db3 extension"), older versions ROS1 ``.bag``;
both play back through ``rs.config.enable_device_from_file``, as the RealSense Viewer's files do.
Used by tests/test_calibrate_depth.py and by scripts/dev/make_bag_fixture.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def recorder_suffix() -> str:
    """The file suffix the installed pyrealsense2 records to (``.db3`` or ``.bag``)."""
    from importlib import metadata

    import pyrealsense2 as rs

    version = getattr(rs, "__version__", None) or metadata.version("pyrealsense2")
    major, minor = (int(x) for x in version.split(".")[:2])
    return ".db3" if (major, minor) >= (2, 56) else ".bag"


def write_realsense_recording(
    path: Path,
    depth: np.ndarray,
    depth_scale: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    fps: int = 30,
    camera: str | None = "Intel RealSense D405",
) -> Path:
    """Record ``depth`` ((N, H, W) uint16, ``depth_scale`` metres per unit, pinhole
    intrinsics [px]) into ``path`` as a camera named ``camera`` would have streamed it (None:
    no name); returns ``path``."""
    import pyrealsense2 as rs

    n, h, w = depth.shape
    device = rs.software_device()
    if camera is not None:
        device.register_info(rs.camera_info.name, camera)
    sensor = device.add_sensor("Depth")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, fx, fy, cx, cy
    intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = rs.stream.depth, 0, 0
    stream.width, stream.height, stream.fps, stream.bpp = w, h, fps, 2
    stream.fmt, stream.intrinsics = rs.format.z16, intr
    profile = sensor.add_video_stream(stream)
    sensor.add_read_only_option(rs.option.depth_units, float(depth_scale))
    device.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(4)
    sensor.open(profile)
    sensor.start(queue)
    try:
        for i in range(n):
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(depth[i], dtype=np.uint16)
            frame.bpp, frame.stride = 2, 2 * w
            frame.timestamp, frame.frame_number = i * 1000.0 / fps, i
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.profile = profile.as_video_stream_profile()
            frame.depth_units = float(depth_scale)
            sensor.on_video_frame(frame)
            queue.wait_for_frame(5000)  # recorded once it went through the sensor
    finally:
        sensor.stop()
        sensor.close()
        del recorder  # closes the file
    return path
