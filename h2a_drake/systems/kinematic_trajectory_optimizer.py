"""The ``KinematicTrajectoryOptimizer`` system: phases to plan -> a verified joint trajectory (paper §4).

Thin: it reads its ports and calls :func:`h2a_drake.planning.phases.plan_phases` (the octree collision world
built once per plan from the observed cloud, Drake KinematicTrajectoryOptimization with a dense re-check,
RRT-Connect fallback, Toppra timing). Planning is slow, so it runs in a forced unrestricted update event
(``ExecuteForcedEvents``) and the result lives in abstract state, exposed by the ``plan`` port.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import PointCloud
from pydrake.systems.framework import EventStatus, LeafSystem

from h2a_drake.errors import H2AError
from h2a_drake.planning.collision_world import CollisionWorldParams
from h2a_drake.planning.phases import PlanResult, WorldCache, plan_phases
from h2a_drake.planning.trajopt import TrajOptParams


@dc.dataclass
class KinematicTrajectoryOptimizerParams:
    world: CollisionWorldParams = dc.field(default_factory=CollisionWorldParams)
    trajopt: TrajOptParams = dc.field(default_factory=TrajOptParams)
    #: The robot base pose in the world (the planning plant's weld), xyz m + rpy rad.
    base_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The robot kind (:mod:`h2a_drake.robots.kinds`); ``arm.state_estimated`` is [q; v] of its chain.
    robot: str = "panda"

    def X_WBase(self) -> RigidTransform:
        from pydrake.math import RollPitchYaw

        return RigidTransform(RollPitchYaw(self.base_rpy), self.base_xyz)


def cloud_points(cloud) -> np.ndarray:
    """A PointCloud or an (N,3) array -> finite (N,3) points."""
    pts = cloud.xyzs().T if isinstance(cloud, PointCloud) else np.asarray(cloud, float).reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


class KinematicTrajectoryOptimizer(LeafSystem):
    """Plans the requested phases through the point-cloud world.

    .. pydrake_system::

        name: KinematicTrajectoryOptimizer
        input_ports:
        - scene_cloud
        - object_clouds
        - arm.state_estimated
        - plan_request
        - plan_alternatives
        output_ports:
        - plan

    - ``scene_cloud``: PointCloud, world frame, the scene less the task objects (or everything);
    - ``object_clouds``: dict name -> (N,3) world-frame array of each task object (optional);
    - ``arm.state_estimated``: [q (n); v (n)] of the robot's chain (the Panda n = 7, TIAGo 11);
    - ``plan_request``: list of :class:`~h2a_drake.planning.phases.PhaseRequest`;
    - ``plan_alternatives`` (optional): a list of such lists, planned in order when ``plan_request`` fails,
      until one plans (the plan's ``candidate`` says which; ``refused`` the reasons of those before it); when
      none does, the plan is ``plan_request``'s failure;
    - ``plan``: :class:`~h2a_drake.planning.phases.PlanResult` (``success=False``, reason "not planned yet"
      until the first event).
    """

    def __init__(self, params: KinematicTrajectoryOptimizerParams | None = None):
        super().__init__()
        self._params = params or KinematicTrajectoryOptimizerParams()
        self._scene = self.DeclareAbstractInputPort("scene_cloud", AbstractValue.Make(PointCloud()))
        self._objects = self.DeclareAbstractInputPort("object_clouds", AbstractValue.Make({}))
        from h2a_drake.robots.kinds import robot_dof

        self._dof = robot_dof(self._params.robot)
        self._state = self.DeclareVectorInputPort("arm.state_estimated", 2 * self._dof)
        self._request = self.DeclareAbstractInputPort("plan_request", AbstractValue.Make([]))
        self._alternatives = self.DeclareAbstractInputPort("plan_alternatives", AbstractValue.Make([]))
        self._plan_index = self.DeclareAbstractState(
            AbstractValue.Make(PlanResult(False, "not planned yet", [])))
        self.DeclareStateOutputPort("plan", self._plan_index)
        self.DeclareForcedUnrestrictedUpdateEvent(self._UpdatePlan)

    def _UpdatePlan(self, context, state) -> EventStatus:
        scene = cloud_points(self._scene.Eval(context))
        objects = self._objects.Eval(context) if self._objects.HasValue(context) else {}
        q = np.asarray(self._state.Eval(context))[:self._dof]
        request = self._request.Eval(context)
        p = self._params
        if not request:
            result = PlanResult(False, "empty plan request", [])
        else:
            alternatives = self._alternatives.Eval(context) if self._alternatives.HasValue(context) else []
            try:
                cache = WorldCache(scene, {k: cloud_points(v) for k, v in objects.items()}, p.world, p.X_WBase(),
                                   robot=p.robot)
                tried = []  # the request, then each alternative, until one plans
                for k, phases in enumerate([request, *alternatives]):
                    tried.append(plan_phases(cache, q, list(phases), p.trajopt))
                    tried[-1].candidate = k
                    if tried[-1].success:
                        break
                # The plan that planned, or else the request's own failure; the others' reasons with it.
                result = tried[-1] if tried[-1].success else tried[0]
                result.refused = [r.reason for r in tried if r is not result]
            except H2AError as exc:  # bad input (a shape, a missing object): a failure, not a crash
                result = PlanResult(False, str(exc), [], failed_constraint="input")
        state.get_mutable_abstract_state(int(self._plan_index)).set_value(result)
        return EventStatus.Succeeded()
