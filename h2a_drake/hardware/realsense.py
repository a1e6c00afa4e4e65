"""``RealSenseRgbd``: a camera read in this process through pyrealsense2, as a hardware station's camera.

The alternative to images over LCM (``source: realsense`` in a backend camera). Colour (RGB8) and depth
(Z16) streams at the calibrated width and height; depth is aligned to the colour image and scaled to
metres (0 where the camera has no depth), so ``camera{i}.intrinsics`` (the calibration) describe both.
Frames are polled, never waited for, at ``fps``; the outputs hold the latest pair.

pyrealsense2 is not a dependency of the project: without it (or without a camera) the station fails to
build with one clear line. The frame conversion is separate (:func:`frames_to_images`) and tested with
synthetic frames; the device path is not tested without the hardware.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from h2a_drake.config import HardwareCamera
from h2a_drake.errors import H2AError


def frames_to_images(color_rgb: np.ndarray, depth_raw: np.ndarray, depth_scale: float):
    """(H,W,3) uint8 RGB and (H,W) uint16 raw depth -> (ImageRgba8U, ImageDepth32F in metres)."""
    color_rgb = np.asarray(color_rgb)
    depth_raw = np.asarray(depth_raw)
    h, w = depth_raw.shape
    if color_rgb.shape != (h, w, 3):
        raise ValueError(f"colour {color_rgb.shape} and depth {depth_raw.shape} frames differ in size")
    rgb = ImageRgba8U(w, h)
    rgb.mutable_data[..., :3] = color_rgb
    rgb.mutable_data[..., 3] = 255
    depth = ImageDepth32F(w, h)
    depth.mutable_data[..., 0] = depth_raw.astype(np.float32) * np.float32(depth_scale)
    return rgb, depth


class _RealSensePipeline:
    """The device: a started pyrealsense2 pipeline with depth aligned to colour."""

    def __init__(self, camera: HardwareCamera, fps: int):
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise H2AError(f"camera {camera.name!r} has source realsense but pyrealsense2 is not installed "
                           f"(pip install pyrealsense2, or publish its images over LCM: source lcm)") from None
        self._rs = rs
        config = rs.config()
        if camera.serial:
            config.enable_device(camera.serial)
        config.enable_stream(rs.stream.color, camera.width, camera.height, rs.format.rgb8, fps)
        config.enable_stream(rs.stream.depth, camera.width, camera.height, rs.format.z16, fps)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(config)
        except RuntimeError as e:
            raise H2AError(f"camera {camera.name!r}: cannot start the RealSense "
                           f"{camera.serial or '(first found)'}: {str(e).splitlines()[0]}") from e
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self._align = rs.align(rs.stream.color)

    def poll(self):
        """(colour RGB uint8, raw depth uint16) of the newest frame pair, or None when none is new."""
        frames = self._pipeline.poll_for_frames()
        if not frames:
            return None
        frames = self._align.process(frames)
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            return None
        return np.asanyarray(color.get_data()).copy(), np.asanyarray(depth.get_data()).copy()


class RealSenseRgbd(LeafSystem):
    """Colour and depth images of one RealSense (or of any ``source`` with ``poll()`` and ``depth_scale``).

    .. pydrake_system::

        name: RealSenseRgbd
        output_ports:
        - rgb_image
        - depth_image
    """

    def __init__(self, camera: HardwareCamera, fps: int = 30, source=None):
        super().__init__()
        self._camera = camera
        self._source = source if source is not None else _RealSensePipeline(camera, fps)
        blank_rgb, blank_depth = ImageRgba8U(camera.width, camera.height), ImageDepth32F(camera.width, camera.height)
        self._rgb = self.DeclareAbstractState(AbstractValue.Make(blank_rgb))
        self._depth = self.DeclareAbstractState(AbstractValue.Make(blank_depth))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / fps, 0.0, self._Poll)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Poll)
        self.DeclareStateOutputPort("rgb_image", self._rgb)
        self.DeclareStateOutputPort("depth_image", self._depth)

    def _Poll(self, context, state):
        frames = self._source.poll()
        if frames is None:
            return
        rgb, depth = frames_to_images(*frames, self._source.depth_scale)
        if (rgb.width(), rgb.height()) != (self._camera.width, self._camera.height):
            raise H2AError(f"camera {self._camera.name!r} delivers {rgb.width()}x{rgb.height()} images, "
                           f"calibrated for {self._camera.width}x{self._camera.height}")
        state.get_mutable_abstract_state(int(self._rgb)).set_value(rgb)
        state.get_mutable_abstract_state(int(self._depth)).set_value(depth)
