"""RealSenseRgbd: the latest colour/depth frame pair of a (here synthetic) source as Drake images, depth in
metres aligned to colour; without pyrealsense2, one clear line."""

import builtins

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from h2a_drake.config import HardwareCamera
from h2a_drake.errors import H2AError
from h2a_drake.hardware.realsense import RealSenseRgbd, frames_to_images


class _FakeSource:
    depth_scale = 0.001  # the D435's: raw units of 1 mm

    def __init__(self, w, h):
        self.frames = 0
        self._w, self._h = w, h

    def poll(self):
        self.frames += 1
        rgb = np.zeros((self._h, self._w, 3), np.uint8)
        rgb[..., 0] = self.frames
        depth = np.full((self._h, self._w), 750, np.uint16)
        depth[0, 0] = 0  # no depth there
        return rgb, depth


def test_outputs_the_newest_frames_in_metres():
    cam = HardwareCamera(name="camera0", source="realsense", width=8, height=6)
    source = _FakeSource(8, 6)
    dut = RealSenseRgbd(cam, fps=30, source=source)
    sim = Simulator(dut)
    sim.Initialize()
    ctx = sim.get_context()
    rgb = dut.GetOutputPort("rgb_image").Eval(ctx)
    assert (rgb.width(), rgb.height()) == (8, 6) and rgb.data[0, 0, 0] == 1 and rgb.data[0, 0, 3] == 255
    sim.AdvanceTo(0.1)  # 30 Hz: polls at 0, 1/30, 2/30, 3/30
    assert dut.GetOutputPort("rgb_image").Eval(ctx).data[0, 0, 0] == source.frames >= 4
    depth = dut.GetOutputPort("depth_image").Eval(ctx).data[..., 0]
    assert depth[0, 0] == 0.0 and depth[3, 4] == pytest.approx(0.75)


def test_frame_size_mismatch_is_refused():
    with pytest.raises(ValueError):
        frames_to_images(np.zeros((6, 8, 3), np.uint8), np.zeros((5, 8), np.uint16), 0.001)
    cam = HardwareCamera(name="camera0", source="realsense", width=16, height=12)
    with pytest.raises(H2AError, match="delivers 8x6 images, calibrated for 16x12"):
        Simulator(RealSenseRgbd(cam, source=_FakeSource(8, 6))).Initialize()


def test_without_pyrealsense2_one_clear_line(monkeypatch):
    real_import = builtins.__import__

    def no_realsense(name, *args, **kwargs):
        if name == "pyrealsense2":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_realsense)
    with pytest.raises(H2AError, match="pyrealsense2 is not installed"):
        RealSenseRgbd(HardwareCamera(name="camera0", source="realsense"))
