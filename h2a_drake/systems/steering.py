"""Steering: particle-filter steering of the joint reverse diffusion (paper Alg. 3), or the rejection baseline.

Thin: it reads the bound priors and the observed scene, builds the composition problem (Γ and S), runs
:func:`h2a_drake.steering.compose.compose`, and turns the chosen composition into the phases the trajectory
optimiser plans (reach, grasp, lift, carry, interaction, release/retreat).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud
from pydrake.systems.framework import EventStatus, LeafSystem

from h2a_drake.planning.assembly import AGENT_OBJECT, settling_tails, tool_cloud_motion
from h2a_drake.planning.kinematics import ik_dls, pose_error, rotation_log
from h2a_drake.planning.phases import PhaseRequest
from h2a_drake.planning.score import ScoreParams
from h2a_drake.video.geometry import so3_exp
from h2a_drake.steering.compose import ComposeParams, CompositionProblem, CompositionResult, compose


@dc.dataclass
class SteeringSystemParams:
    compose: ComposeParams = dc.field(default_factory=ComposeParams)
    lift_height: float = 0.06  # m, straight up after closing the hand
    retreat_distance: float = 0.08  # m, back along the hand's approach after a release
    #: Commanded width when grasping: below 0 so that the hand squeezes with ~25-35 N per finger even on a
    #: thin wall (the width controller is a PD on the finger positions; see h2a_drake.ports).
    close_width: float = -0.03
    open_width: float = 0.08
    #: Tool points this close above the table are not carried as part of the grasped tool (they touch the
    #: table at the grasp and would read as a collision at the start of the lift).
    tool_bottom_margin: float = 0.05  # the table box reaches a cell or two above z = 0; tool cells tilt with the hand
    table_z: float = 0.0
    #: The carry from the lift to an object–object segment's start moves the TCP along a straight line,
    #: raised by up to ``carry_arc_m`` in the middle, with the hand's orientation interpolated (a joint-space
    #: line can swing a held cup through large tilts and spill or drop it). One waypoint per
    #: ``carry_step_m`` / ``carry_step_deg``; falls back to a free-space motion when it collides or IK fails.
    carry_arc_m: float = 0.05
    carry_step_m: float = 0.03
    carry_step_deg: float = 6.0
    #: The robot (:mod:`h2a_drake.robots.kinds`) whose kinematics Γ and the phases use, and its base pose in W
    #: (None: identity). ``arm.state_estimated`` is [q; v] of its chain; its kinematics hold the fingers at
    #: ``open_width`` (the Panda: the planning default).
    robot: str = "panda"
    X_WBase: object = None
    #: Score each particle's waypoints for collisions of the robot with itself (Drake's check on the robot
    #: alone; :func:`h2a_drake.planning.score.self_collision`).
    self_collision: bool = True


@dc.dataclass
class SteeringOutput:
    ready: bool
    result: CompositionResult | None
    requests: list
    planning_clouds: dict
    summary: dict
    planning_scene: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 3)))
    #: The next compositions' requests, best first (``result.alternatives``), for when ``requests`` fails.
    alternatives: list = dc.field(default_factory=list)


def _cloud_points(cloud) -> np.ndarray:
    pts = cloud.xyzs().T if isinstance(cloud, PointCloud) else np.asarray(cloud, float).reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _to_cloud(points: np.ndarray) -> PointCloud:
    pc = PointCloud(len(points))
    if len(points):
        pc.mutable_xyzs()[:] = np.asarray(points, np.float32).T
    return pc


class Steering(LeafSystem):
    """Composes the skeleton's interaction segments under the scene's and robot's constraints.

    .. pydrake_system::

        name: Steering
        input_ports:
        - prior_set
        - scene_cloud
        - object_clouds
        - arm.state_estimated
        output_ports:
        - composition
        - plan_request
        - plan_alternatives
        - planning_object_clouds
        - planning_scene_cloud
        - steering
    """

    def __init__(self, params: SteeringSystemParams, releases: dict[str, bool] | None = None, *, meshcat=None):
        super().__init__()
        self._meshcat = meshcat
        #: Meshcat paths of the drawn particle steps (see :mod:`h2a_drake.views`), in step order.
        self.particle_paths: list[str] = []
        from h2a_drake.planning.collision_world import build_collision_world
        from h2a_drake.planning.distance_field import RobotSpheres, batch_kinematics

        self._params = params
        self._releases = releases or {}
        if params.robot == "panda" and params.X_WBase is None:
            world = build_collision_world(None)
        else:
            from h2a_drake.planning.collision_world import CollisionWorldParams

            world = build_collision_world(None, CollisionWorldParams(finger_width=params.open_width),
                                          X_WBase=params.X_WBase, robot=params.robot)
        self._world = world  # the robot alone: its checker scores self-collision
        self._kin = batch_kinematics(world)
        self._dof = self._kin.num_joints
        self._spheres = RobotSpheres.from_world(world, self._kin)
        from h2a_drake.systems.prior_sampler import PriorSet

        self._priors = self.DeclareAbstractInputPort("prior_set", AbstractValue.Make(PriorSet([], [], {}, {})))
        self._scene = self.DeclareAbstractInputPort("scene_cloud", AbstractValue.Make(PointCloud()))
        self._objects = self.DeclareAbstractInputPort("object_clouds", AbstractValue.Make({}))
        self._state = self.DeclareVectorInputPort("arm.state_estimated", 2 * self._dof)
        empty = SteeringOutput(False, None, [], {}, {"ready": False})
        self._index = self.DeclareAbstractState(AbstractValue.Make(empty))
        self.DeclareStateOutputPort("steering", self._index)
        # Every output is read from the state the event writes: computed again only when it changes (with the
        # default prerequisites, time included, the plan downstream was rebuilt at every control step).
        only_state = {self.abstract_state_ticket(self._index)}
        self.DeclareAbstractOutputPort("composition", lambda: AbstractValue.Make({}),
                                       lambda c, o: o.set_value(self._out(c).summary), prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("plan_request", lambda: AbstractValue.Make([]),
                                       lambda c, o: o.set_value(self._out(c).requests), prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("plan_alternatives", lambda: AbstractValue.Make([]),
                                       lambda c, o: o.set_value(self._out(c).alternatives),
                                       prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("planning_object_clouds", lambda: AbstractValue.Make({}),
                                       lambda c, o: o.set_value(self._out(c).planning_clouds),
                                       prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("planning_scene_cloud", lambda: AbstractValue.Make(PointCloud()),
                                       lambda c, o: o.set_value(_to_cloud(self._out(c).planning_scene)),
                                       prerequisites_of_calc=only_state)
        self.DeclareForcedUnrestrictedUpdateEvent(self._Compose)

    def _out(self, context) -> SteeringOutput:
        return context.get_abstract_state(int(self._index)).get_value()

    @property
    def compose_params(self) -> ComposeParams:
        """How the composition event composes (steering or rejection, particles, restarts)."""
        return self._params.compose

    def problem(self, context) -> CompositionProblem | None:
        """The composition problem of the inputs in ``context`` (None until the priors are bound): what
        :meth:`_Compose` hands to :func:`~h2a_drake.steering.compose.compose` (and ``benchmarks.bench_compose``
        times)."""
        inputs = self._inputs(context)
        return None if inputs is None else self._problem(*inputs)

    def _inputs(self, context) -> tuple | None:
        """(bound priors, scene points, {object: points}, arm positions), or None until the priors are bound."""
        prior_set = self._priors.Eval(context)
        if not prior_set.ready:
            return None
        scene = _cloud_points(self._scene.Eval(context))
        objects = {k: _cloud_points(v) for k, v in self._objects.Eval(context).items()}
        return prior_set, scene, objects, np.asarray(self._state.Eval(context))[:self._dof]

    def _problem(self, prior_set, scene: np.ndarray, objects: dict, q: np.ndarray) -> CompositionProblem:
        from h2a_drake.planning.distance_field import SceneClearance
        from h2a_drake.robots.kinds import hand_of
        from h2a_drake.steering.compose import GraspTermParams

        # The grasp term judges the robot's own hand, opened as wide as the executor opens it.
        grasp = GraspTermParams(hand=hand_of(self._params.robot), open_width=self._params.open_width)
        return CompositionProblem(prior_set.phases, prior_set.priors, prior_set.X_W_body, prior_set.X_W_cloud,
                                  q, self._kin, self._spheres, SceneClearance(scene, objects),
                                  object_clouds=objects, grasp=grasp,
                                  self_free=self._world.collision_free if self._params.self_collision else None)

    def _Compose(self, context, state) -> EventStatus:
        inputs = self._inputs(context)
        if inputs is None:
            return EventStatus.Failed(self, "no bound priors: run the PriorSampler first")
        prior_set, scene, objects, q = inputs
        problem = self._problem(*inputs)
        history = None
        if self._meshcat is not None:
            from h2a_drake.views import ParticleHistory

            history = ParticleHistory()
            problem.observer = history.record
        result = compose(problem, self.compose_params)
        if history is not None:
            from h2a_drake.views import publish_clouds, publish_particles

            publish_clouds(self._meshcat, scene, objects)
            self.particle_paths = publish_particles(self._meshcat, history)
        requests = self.requests(result, q, prior_set.X_W_cloud, objects)
        alternatives = [self.requests(a, q, prior_set.X_W_cloud, objects) for a in result.alternatives]
        planning, planning_scene = self.planning_clouds(prior_set, scene, objects)
        summary = {
            "ready": True,
            "method": result.method,
            "feasible": result.success,
            "score_terms": result.report,
            "num_assemblies": result.num_evaluations,
            "planning_wall_time_s": result.wall_time_s,
            "attempts": result.attempts,
            "restarts_stopped_for_time": result.stopped_for_time,
            "attempts_abandoned": result.abandoned,
            "phases": [{"name": s.name, "kind": s.kind, "tool": s.tool, "target": s.target,
                        "X_rel": np.round(s.X_rel[0], 5).tolist()} for s in result.segments],
            "steps": result.history,
            "alternatives": [{"feasible": a.success, "score_terms": a.report} for a in result.alternatives],
        }
        state.get_mutable_abstract_state(int(self._index)).set_value(
            SteeringOutput(True, result, requests, planning, summary, planning_scene, alternatives))
        return EventStatus.Succeeded()

    def planning_clouds(self, prior_set, scene: np.ndarray, objects: dict) -> tuple[dict, np.ndarray]:
        """The clouds the trajectory optimiser plans against.

        A grasped tool carries what lies inside it (e.g. the spheres in a cup, seen through its opening and
        left in the scene cloud by perception): scene points within its bounding box (+1 cm) join its cloud.
        Its points within ``tool_bottom_margin`` of the table are dropped: they touch the table at the grasp.
        """
        p = self._params
        planning = dict(objects)
        keep = np.ones(len(scene), bool)
        for ph in prior_set.phases:
            if ph.kind != AGENT_OBJECT or ph.tool not in planning or not len(planning[ph.tool]):
                continue
            pts = planning[ph.tool]
            lo, hi = pts.min(0) - 0.01, pts.max(0) + 0.01
            inside = np.all((scene >= lo) & (scene <= hi), axis=1) & (scene[:, 2] > p.table_z + p.tool_bottom_margin)
            pts = np.vstack([pts, scene[inside & keep]])
            keep &= ~inside
            planning[ph.tool] = pts[pts[:, 2] > p.table_z + p.tool_bottom_margin]
        return planning, scene[keep]

    def _cartesian(self, q_from: np.ndarray, offset_E: np.ndarray | None, offset_W: np.ndarray | None,
                   steps: int = 5) -> np.ndarray:
        """Waypoints (steps, n) moving the TCP by ``offset_E`` (hand frame) and/or ``offset_W`` (world)."""
        X0 = self._kin.tcp_pose(q_from[None])[0]
        q = q_from[None].copy()
        out = []
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            X = X0.copy()
            if offset_E is not None:
                X[:3, 3] += X0[:3, :3] @ (s * offset_E)
            if offset_W is not None:
                X[:3, 3] += s * offset_W
            q, _ = ik_dls(self._kin, X[None], q, iterations=30, joint_weights=self._kin.joint_weights)
            out.append(q[0].copy())
        return np.array(out)

    def _retreat(self, q_from: np.ndarray) -> np.ndarray:
        """The release's waypoints: the TCP ``retreat_distance`` back along the hand's approach and 3 cm up;
        where IK folds the robot into itself on that way (TIAGo's arm into its head, HangMugTree S1 seed 104,
        session 15), straight up by as much instead, when that is free of itself."""
        p = self._params
        back = self._cartesian(q_from, np.array([0.0, 0.0, -p.retreat_distance]), np.array([0.0, 0.0, 0.03]))
        if np.all(self._world.collision_free(back)):
            return back
        up = self._cartesian(q_from, None, np.array([0.0, 0.0, p.retreat_distance + 0.03]))
        return up if np.all(self._world.collision_free(up)) else back

    def _carry(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray | None:
        """Waypoints (K,n) from q_from to q_to moving the TCP straight (raised by an arc) and turning it
        uniformly, solved by damped least squares; None when IK misses a pose by more than 5 mm / 3 deg,
        jumps by more than 0.5 rad between waypoints, or ends elsewhere than q_to."""
        p = self._params
        X0, X1 = self._kin.tcp_pose(np.stack([q_from, q_to]))
        dR = X0[:3, :3].T @ X1[:3, :3]
        w = rotation_log(dR[None])[0]
        n = int(np.clip(max(np.linalg.norm(X1[:3, 3] - X0[:3, 3]) / p.carry_step_m,
                            np.degrees(np.linalg.norm(w)) / p.carry_step_deg), 2, 40))
        s = np.linspace(0.0, 1.0, n + 1)[1:]
        X = np.repeat(X0[None], n, axis=0)
        X[:, :3, :3] = X0[:3, :3] @ so3_exp(s[:, None] * w)
        X[:, :3, 3] = X0[:3, 3] + s[:, None] * (X1[:3, 3] - X0[:3, 3])
        X[:, 2, 3] += p.carry_arc_m * np.sin(np.pi * s)
        # Seeded by the joint-space line between the ends (all at once): each solution stays near it, so
        # the redundant arm does not drift to another branch on the way.
        Q, _ = ik_dls(self._kin, X, q_from[None] + s[:, None] * (q_to - q_from)[None], iterations=60,
                      joint_weights=self._kin.joint_weights)
        e, _ = pose_error(self._kin.tcp_pose(Q), X)
        dr, dp = np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)
        jumps = np.abs(np.diff(np.vstack([q_from[None], Q]), axis=0)).max()
        if np.max(dp) > 0.005 or np.degrees(np.max(dr)) > 3.0 or np.max(np.abs(Q[-1] - q_to)) > 0.05 or jumps > 0.5:
            return None
        Q[-1] = q_to
        return np.vstack([q_from[None], Q])

    def requests(self, result: CompositionResult, q_start: np.ndarray, X_W_cloud: dict | None = None,
                 object_clouds: dict | None = None) -> list[PhaseRequest]:
        """The chosen composition as the trajectory optimiser's phases (``X_W_cloud``: the objects' observed
        cloud frames, to place the clouds of objects it moves; None: they stay where they were seen). The hand
        is kept off an object–object target up to the segment's settling tail (measured on the tool's
        ``object_clouds``; without frames, the last ``settle_waypoints``)."""
        p = self._params
        sp = ScoreParams()
        tails = settling_tails(result.assembly, X_W_cloud, object_clouds, sp.settle_distance,
                               sp.settle_waypoints) if X_W_cloud else {}
        out: list[PhaseRequest] = []
        held, q_last = None, np.asarray(q_start, float)
        qs = [q[0] for q in result.assembly.q]  # (H,n) per segment
        # Objects placed by an object-object segment lie where it left them for every later phase: the
        # transform of the observed cloud to there, X_WA(H) · X_WA(observed)⁻¹, X_WA(H) = X_WE(H) · X_AE⁻¹.
        moved: dict = {}
        for index, (seg, q_seg) in enumerate(zip(result.segments, qs)):
            now = dict(moved) or None
            if seg.kind == AGENT_OBJECT:
                out.append(PhaseRequest(f"reach_{seg.tool}", "free", q_seg[:1], hand_width=p.open_width, moved=now))
                out.append(PhaseRequest(f"grasp_{seg.tool}", "interaction", q_seg, hand_width=p.open_width,
                                        exclude=(seg.tool,), moved=now))
                lift = self._cartesian(q_seg[-1], None, np.array([0.0, 0.0, p.lift_height]))
                out.append(PhaseRequest(f"lift_{seg.tool}", "interaction", np.vstack([q_seg[-1:], lift]),
                                        hand_width=p.close_width, exclude=(seg.tool,), attached=seg.tool, moved=now))
                held, q_last = seg.tool, lift[-1]
            else:
                free = PhaseRequest(f"carry_{seg.tool}", "free", q_seg[:1], hand_width=p.close_width, attached=held,
                                    moved=now)
                carry = self._carry(q_last, q_seg[0]) if held is not None else None
                out.append(free if carry is None else
                           PhaseRequest(f"carry_{seg.tool}", "interaction", carry, hand_width=p.close_width,
                                        attached=held, fallback=free, moved=now))
                out.append(PhaseRequest(f"{seg.name}", "interaction", q_seg, hand_width=p.close_width,
                                        exclude=(seg.tool, seg.target), robot_exclude=(seg.tool,), attached=held,
                                        robot_check_until=(int(np.argmax(tails[index][0])) if index in tails
                                                           else len(q_seg) - sp.settle_waypoints) - 1,
                                        moved=now))
                if X_W_cloud and seg.tool in X_W_cloud:
                    moved[seg.tool] = tool_cloud_motion(result.assembly, index, X_W_cloud)[0, -1]
                if self._releases.get(seg.name, True):
                    back = self._retreat(q_seg[-1])
                    out.append(PhaseRequest(f"release_{seg.tool}", "interaction", np.vstack([q_seg[-1:], back]),
                                            hand_width=p.open_width, exclude=(seg.tool, seg.target),
                                            moved=dict(moved)))
                    held = None
                q_last = out[-1].waypoints[-1]
        return out
