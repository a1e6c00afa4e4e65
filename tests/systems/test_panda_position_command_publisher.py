"""PandaPositionCommandPublisher: lcmt_panda_command as PandaCommandSender fills it, wall-clock stamped,
nothing before ``ready``."""

import time

import numpy as np
from drake import lcmt_panda_command
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import PandaCommandSender, PandaControlMode
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem
from pydrake.systems.primitives import ConstantVectorSource

from h2a_drake.hardware.messages import PandaPositionCommandPublisher

Q = np.array([0.1, -0.7, 0.05, -2.3, 0.02, 1.6, 0.8])


def _collect(lcm, channel):
    got = []
    lcm.Subscribe(channel, lambda data: got.append(lcmt_panda_command.decode(data)))
    return got


def test_publishes_what_panda_command_sender_would_with_a_wall_clock_utime():
    lcm = DrakeLcm("memq://publisher-test")
    ours, drakes = _collect(lcm, "OURS"), _collect(lcm, "DRAKE")
    b = DiagramBuilder()
    q = b.AddSystem(ConstantVectorSource(Q))
    ready = b.AddSystem(ConstantVectorSource([1.0]))
    pub = b.AddSystem(PandaPositionCommandPublisher(lcm, "OURS", 0.002))
    b.Connect(q.get_output_port(), pub.GetInputPort("position"))
    b.Connect(ready.get_output_port(), pub.GetInputPort("ready"))
    sender = b.AddSystem(PandaCommandSender(7, PandaControlMode.kPosition))
    b.Connect(q.get_output_port(), sender.get_position_input_port())
    ref = b.AddSystem(LcmPublisherSystem.Make("DRAKE", lcmt_panda_command, lcm, publish_period=0.002,
                                              use_cpp_serializer=True))
    b.Connect(sender.get_output_port(), ref.get_input_port())
    sim = Simulator(b.Build())
    t_wall = time.time()
    sim.AdvanceTo(0.01)
    while lcm.HandleSubscriptions(0) > 0:
        pass
    assert len(ours) == len(drakes) == 6  # t = 0, 2, ..., 10 ms
    for a, d in zip(ours, drakes):
        assert abs(a.utime * 1e-6 - t_wall) < 5.0  # the wall clock, which drake-franka-driver checks
        a.utime = d.utime
        assert a.encode() == d.encode()


def test_nothing_is_published_before_ready_or_with_nan():
    lcm = DrakeLcm("memq://publisher-gate")
    got = _collect(lcm, "CMD")
    dut = PandaPositionCommandPublisher(lcm, "CMD", 0.002)
    sim = Simulator(dut)
    ctx = sim.get_mutable_context()
    dut.GetInputPort("position").FixValue(ctx, Q)
    dut.GetInputPort("ready").FixValue(ctx, [0.0])
    sim.AdvanceTo(0.02)
    dut.GetInputPort("ready").FixValue(ctx, [1.0])
    dut.GetInputPort("position").FixValue(ctx, np.full(7, np.nan))
    sim.AdvanceTo(0.04)
    while lcm.HandleSubscriptions(0) > 0:
        pass
    assert got == []
    dut.GetInputPort("position").FixValue(ctx, Q)
    sim.AdvanceTo(0.05)
    while lcm.HandleSubscriptions(0) > 0:
        pass
    assert len(got) == 5 and np.allclose(got[-1].joint_position, Q)
