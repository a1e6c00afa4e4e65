"""PriorSampler: binds the skeleton's diffusion priors to the observed object clouds, once per plan."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from h2a_drake.steering.compose import BoundPrior, InteractionPhase
from h2a_drake.video.fitting import object_frame_from_points


@dc.dataclass
class PriorSet:
    """The bound priors of one plan, with the object frames their samples live in."""

    phases: list  # InteractionPhase per prior
    priors: list  # BoundPrior per phase
    X_W_body: dict  # object -> (4,4) body pose from perception
    X_W_cloud: dict  # object -> (4,4) cloud frame (centroid x, y; bottom z; world axes: fitting.CLOUD_FRAME)
    ready: bool = False


class PriorSampler(LeafSystem):
    """Encodes each interaction phase's conditioning (object clouds in their frames) into its prior.

    Agent–object priors are conditioned on the tool's cloud in its body frame (as its grasps were
    recorded); object–object priors on the tool's and target's clouds in their cloud frames (as the video
    stage extracted them). Runs in a forced unrestricted update (``ExecuteForcedEvents``).

    .. pydrake_system::

        name: PriorSampler
        input_ports:
        - object_clouds
        - object_poses
        output_ports:
        - prior_set
    """

    def __init__(self, phases: list[InteractionPhase], priors: list, seed: int = 0):
        super().__init__()
        if len(phases) != len(priors):
            raise ValueError("one prior per interaction phase")
        self._phases, self._priors, self._seed = list(phases), list(priors), seed
        self._clouds = self.DeclareAbstractInputPort("object_clouds", AbstractValue.Make({}))
        self._poses = self.DeclareAbstractInputPort("object_poses", AbstractValue.Make({}))
        self._index = self.DeclareAbstractState(AbstractValue.Make(PriorSet([], [], {}, {}, False)))
        self.DeclareStateOutputPort("prior_set", self._index)
        self.DeclareForcedUnrestrictedUpdateEvent(self._Bind)

    def _Bind(self, context, state) -> EventStatus:
        clouds = self._clouds.Eval(context)
        poses = self._poses.Eval(context)
        X_body = {k: (v.GetAsMatrix4() if hasattr(v, "GetAsMatrix4") else np.asarray(v)) for k, v in poses.items()}
        X_cloud = {k: object_frame_from_points(np.asarray(v)) for k, v in clouds.items() if len(v)}
        bound = []
        for ph, prior in zip(self._phases, self._priors):
            for name in (ph.tool, ph.target):
                if name is not None and (name not in X_cloud or name not in X_body):
                    return EventStatus.Failed(self, f"perception found no object {name!r} for phase {ph.name}")
            if ph.kind == "agent_object":
                P_A = _in_frame(clouds[ph.tool], X_body[ph.tool])
                cond = {"P_A": P_A}
            else:
                cond = {"P_A": _in_frame(clouds[ph.tool], X_cloud[ph.tool]),
                        "P_B": _in_frame(clouds[ph.target], X_cloud[ph.target])}
            bound.append(BoundPrior(prior, cond, self._seed))
        state.get_mutable_abstract_state(int(self._index)).set_value(
            PriorSet(self._phases, bound, X_body, X_cloud, True))
        return EventStatus.Succeeded()


def _in_frame(points_W, X_WF) -> np.ndarray:
    P = np.asarray(points_W, float).reshape(-1, 3)
    X_FW = np.linalg.inv(np.asarray(X_WF, float))
    return P @ X_FW[:3, :3].T + X_FW[:3, 3]
