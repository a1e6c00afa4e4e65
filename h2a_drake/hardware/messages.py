"""The wire end of the hardware station: the arm's command publisher and the hand's command mapping.

**Arm.** drake-franka-driver (``--control_mode=position``) takes ``lcmt_panda_command`` on ``PANDA_COMMAND``
and drops any command whose ``utime`` is more than ``--expire_sec`` (0.1 s by default) away from its own
wall clock. Drake's ``PandaCommandSender`` stamps the diagram's context time, which the driver would reject,
and an ``LcmPublisherSystem`` publishes whatever it is given; :class:`PandaPositionCommandPublisher` fills the
same fields as ``PandaCommandSender`` (tested to be identical apart from ``utime``), stamps the wall clock,
and publishes only once the safety layer holds a measured position (``ready``).

**Hand.** drake-franka-driver's Panda-hand driver takes ``lcmt_schunk_wsg_command`` on ``PANDA_HAND_COMMAND``:
``target_position_mm`` is clamped to [0, max width]; a target wider than the current width is a ``move()``,
a narrower one a ``grasp(width, force)`` with ``force`` from the message and tolerances wide enough that any
stop counts as grasped. :class:`HandCommandToWsg` maps the contract's ``hand.command`` onto it:

* ``target_position_mm = 1000 · w``, signed (the WSG messages' convention: "the desired signed distance
  between the fingers"), with ``w`` clipped to the contract's [-0.04, 0.08] m. The sim robot reads it back
  unchanged, so a squeeze (``w < 0``) reaches the simulated PD hand exactly as in direct simulation; the real
  hand driver clamps it to 0, i.e. closes until it stops on the object.
* ``force`` (N): the grasp force the driver applies: ``hand_move_force_n`` for ``w >= 0``; for a squeeze
  ``hand_squeeze_force_n_per_m · (−w)``, at least ``hand_move_force_n`` and at most ``hand_max_force_n``.
  The simulated hand ignores it (its grip force comes from the PD target, see :mod:`h2a_drake.ports`).

``hand.state`` comes back through ``SchunkWsgStatusReceiver``: ``actual_position_mm`` and
``actual_speed_mm_per_s`` become (width m, rate m/s).
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

HAND_MIN_COMMAND = -0.04
HAND_MAX_COMMAND = 0.08


@dc.dataclass
class HandForceParams:
    move_force_n: float = 40.0
    squeeze_force_n_per_m: float = 2000.0
    max_force_n: float = 70.0


def hand_command_to_wsg(width: float, params: HandForceParams) -> tuple[float, float]:
    """(signed target distance between the fingers m, grasp force N) for a ``hand.command`` width."""
    w = float(np.clip(width, HAND_MIN_COMMAND, HAND_MAX_COMMAND)) if np.isfinite(width) else HAND_MAX_COMMAND
    if w >= 0.0:
        return w, float(min(params.move_force_n, params.max_force_n))
    force = min(params.max_force_n, max(params.move_force_n, params.squeeze_force_n_per_m * -w))
    return w, float(force)


class HandCommandToWsg(LeafSystem):
    """``hand.command`` (m) -> the WSG command's signed position (m) and force limit (N); see the module.

    A non-finite command opens the hand (the contract's widest, 0.08 m) rather than passing NaN on.

    .. pydrake_system::

        name: HandCommandToWsg
        input_ports:
        - hand.command
        output_ports:
        - position
        - force_limit
    """

    def __init__(self, params: HandForceParams = HandForceParams()):
        super().__init__()
        self._params = params
        self._in = self.DeclareVectorInputPort("hand.command", 1)
        self.DeclareVectorOutputPort("position", 1, self._CalcPosition)
        self.DeclareVectorOutputPort("force_limit", 1, self._CalcForce)

    def _CalcPosition(self, context, output: BasicVector):
        output.SetAtIndex(0, hand_command_to_wsg(self._in.Eval(context)[0], self._params)[0])

    def _CalcForce(self, context, output: BasicVector):
        output.SetAtIndex(0, hand_command_to_wsg(self._in.Eval(context)[0], self._params)[1])


def panda_position_command(q: np.ndarray, utime: int):
    """An ``lcmt_panda_command`` for joint positions ``q``, as ``PandaCommandSender(n, kPosition)`` fills it."""
    from drake import lcmt_panda_command, lcmt_panda_status

    msg = lcmt_panda_command()
    msg.utime = int(utime)
    msg.num_joint_position = len(q)
    msg.joint_position = [float(x) for x in q]
    msg.num_joint_velocity = 0
    msg.joint_velocity = []
    msg.num_joint_torque = 0
    msg.joint_torque = []
    msg.control_mode_expected = lcmt_panda_status.CONTROL_MODE_POSITION
    return msg


class PandaPositionCommandPublisher(LeafSystem):
    """Publishes the arm's position command as ``lcmt_panda_command`` every ``period``, stamped with the wall
    clock (µs since the Unix epoch, what drake-franka-driver compares with ``--expire_sec``).

    Nothing is published while ``ready`` is 0 (no measured position yet) or the command is not finite.

    .. pydrake_system::

        name: PandaPositionCommandPublisher
        input_ports:
        - position
        - ready
    """

    def __init__(self, lcm, channel: str, period: float, num_joints: int = 7, clock=time.time):
        super().__init__()
        self._lcm = lcm
        self._channel = channel
        self._clock = clock
        self._position = self.DeclareVectorInputPort("position", num_joints)
        self._ready = self.DeclareVectorInputPort("ready", 1)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._Publish)

    def _Publish(self, context):
        if self._ready.Eval(context)[0] < 0.5:
            return
        q = self._position.Eval(context)
        if not np.all(np.isfinite(q)):
            return
        msg = panda_position_command(q, int(round(self._clock() * 1e6)))
        self._lcm.Publish(self._channel, msg.encode())
