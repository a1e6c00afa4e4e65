"""McapLogger: records the robot's signals (and, when connected, clouds and plans) into an MCAP run log."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from h2a_drake.logs.mcap_log import McapRunLog

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


@dc.dataclass
class McapLoggerParams:
    period: float = 0.05  # 20 Hz for joint signals
    cloud_period: float = 1.0  # the scene cloud, when connected, at 1 Hz


class McapLogger(LeafSystem):
    """Writes periodic foxglove messages of its inputs into a :class:`McapRunLog` (owned by the caller).

    Unconnected optional inputs (``scene_cloud``, ``composition``) are skipped.

    .. pydrake_system::

        name: McapLogger
        input_ports:
        - arm.state_estimated
        - arm.position
        - hand.command
        - hand.state
        - scene_cloud (optional)
        - composition (optional)
    """

    def __init__(self, log: McapRunLog, params: McapLoggerParams = McapLoggerParams(), joint_names=None):
        """``joint_names``: the robot chain's (default the Panda's 7); the arm ports are sized by them."""
        super().__init__()
        self._log = log
        self._joints = list(ARM_JOINTS if joint_names is None else joint_names)
        n = len(self._joints)
        self._state = self.DeclareVectorInputPort("arm.state_estimated", 2 * n)
        self._command = self.DeclareVectorInputPort("arm.position", n)
        self._hand_command = self.DeclareVectorInputPort("hand.command", 1)
        self._hand_state = self.DeclareVectorInputPort("hand.state", 2)
        self._cloud = self.DeclareAbstractInputPort("scene_cloud", AbstractValue.Make(np.zeros((0, 3))))
        self._composition = self.DeclareAbstractInputPort("composition", AbstractValue.Make({}))
        self.DeclarePeriodicPublishEvent(params.period, 0.0, self._PublishSignals)
        self.DeclarePeriodicPublishEvent(params.cloud_period, 0.0, self._PublishSlow)

    def _PublishSignals(self, context) -> EventStatus:
        t = context.get_time()
        x = self._state.Eval(context)
        n = len(self._joints)
        self._log.joint_states("/arm/state", t, self._joints, x[:n], x[n:])
        self._log.joint_states("/arm/command", t, self._joints, self._command.Eval(context))
        self._log.joint_states("/hand/command", t, ["width"], self._hand_command.Eval(context))
        h = self._hand_state.Eval(context)
        self._log.joint_states("/hand/state", t, ["width"], h[:1], h[1:])
        return EventStatus.Succeeded()

    def _PublishSlow(self, context) -> EventStatus:
        t = context.get_time()
        if self._cloud.HasValue(context):
            cloud = np.asarray(self._cloud.Eval(context))
            if cloud.size:
                self._log.point_cloud("/perception/scene_cloud", t, cloud)
        if self._composition.HasValue(context):
            composition = self._composition.Eval(context)
            if composition:
                self._log.json("/plan/composition", t, composition)
        return EventStatus.Succeeded()
