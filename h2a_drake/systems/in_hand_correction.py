"""The ``InHandCorrection`` system: looks at a held tool again before it is used, and re-aims the rest of the plan.

Between the trajectory optimiser and the Executor. Its ``plan`` is the optimiser's plan with a short
``observe_<tool>`` hold inserted before every object–object segment (or carry) the task names
(:meth:`~h2a_drake.tasks.base.Task.in_hand_looks`; the hand still, the tool in view).
During that hold the trial's loop forces its event (as the planning stages are forced at the start); the
event then

1. back-projects the cameras' current depth images and measures the held tool's pose
   (:func:`h2a_drake.planning.in_hand.estimate_held_pose`: its catalogue model, expected where the
   perceived pose was carried by the hand from the grasp waypoint, registered by ICP);
2. from the measured pose against the expected one, the tool's displacement in the hand Δ_E, and the TCP
   poses that put the tool where the plan put it, ``X_WE'(h) = X_WE(h) · Δ_E⁻¹``, for every waypoint of the
   segment and of the release after it, solved by damped least squares from the planned configurations;
3. plans those phases and the rest from the held configuration with the tool's cloud riding in the hand
   where it was measured (:func:`h2a_drake.planning.phases.plan_phases`, the optimiser's parameters), and
   splices them after the hold: the phases already executed are unchanged, so the Executor carries on.

Where a task names a segment for a second look (:meth:`~h2a_drake.tasks.base.Task.second_look`: the hang),
the re-aimed segment is split where the TCP is still ``second_look_distance`` from its end, with another hold
and look between the parts: the mug keeps turning in the pinch on its way. Where a task gives the segment an
anchor point on its tool (the handle's hole), the hand is only translated, so that the anchor lands where it
was planned: a hand turned about the pinch's axis turns the pivoting tool less than itself.

A look the task names before a carry (``carry_<tool>``: PrepareTable's bowl, just lifted) is measured with
swing hypotheses about the pinch (a wide bowl pinched by its rim swings 20–50° as it leaves the table) and
re-aims nothing: the carry is planned again from the hold, first straight up, then clear of the tool where it
hangs and where it may swing to on the way, so that it keeps off what it would have swept into; it ends where
it was to end, and the phases after it stand.

When the tool fits the view but not where the hand holds it (it left the hand), the plan ends with the hold and
the report says so (``lost``; the trial's failure reason then names it). When the tool is not seen well enough,
the displacement is negligible, IK misses or the re-aimed phases do not plan, the plan stands as it was and the
report says why. Each event's report is on ``corrections``.
The loops of :mod:`h2a_drake.hardware.run` build the diagram with the correction off (see there).

.. pydrake_system::

    name: InHandCorrection
    input_ports:
    - plan
    - plan_request
    - plan_alternatives
    - scene_cloud
    - object_clouds
    - perception
    - camera0.depth_image
    - camera0.X_WC
    - camera0.intrinsics
    - ...
    - arm.state_estimated
    output_ports:
    - plan
    - corrections
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud
from pydrake.systems.framework import EventStatus, LeafSystem

from h2a_drake.errors import H2AError
from h2a_drake.planning.in_hand import InHandParams, estimate_held_pose, hand_displacement, retarget, swing_envelope
from h2a_drake.planning.phases import PhasePlan, PlanResult
from h2a_drake.systems.kinematic_trajectory_optimizer import KinematicTrajectoryOptimizerParams, cloud_points

OBSERVE_PREFIX = "observe_"
CARRY_PREFIX = "carry_"
FINAL_SUFFIX = "_final"  # the part of a segment after its second look
RAISE_SUFFIX = ".raise"  # a re-planned carry's first, straight rise


@dc.dataclass
class InHandCorrectionParams:
    #: False: the optimiser's plan passes through unchanged (no holds, no corrections).
    enabled: bool = True
    camera_names: list[str] = dc.field(default_factory=lambda: ["camera0"])
    #: (scenario object name, catalogue model) of each object a plan may hold.
    objects: list[tuple[str, str]] = dc.field(default_factory=list)
    model_points: int = 3000
    #: How long the hand holds still before each object–object segment (s), and when in that hold the trial
    #: loop should force the event (:meth:`InHandCorrection.observation_times`): late enough for the arm to
    #: have caught up with its command and the tool to have stopped swinging.
    dwell_s: float = 0.6
    observe_after_s: float = 0.4
    estimate: InHandParams = dc.field(default_factory=InHandParams)
    #: The estimate of a look before a carry (the tool just lifted): started from swings about the pinch too,
    #: and bounded by whether the pinch is still on the tool, not by how far its origin moved (a bowl pinched by
    #: its rim swings 20–50° about the pinch as it is lifted; its far rim drops 5–8 cm).
    carry_estimate: InHandParams = dc.field(default_factory=lambda: InHandParams(
        max_translation=None, max_rotation_deg=60.0, swing_hypotheses_deg=(20.0, 40.0)))
    #: The carry after such a look is planned clear of the tool swung this much further than measured, about
    #: the measured swing's axis (deg; see :func:`~h2a_drake.planning.in_hand.swing_envelope`).
    carry_swing_margin_deg: float = 15.0
    #: The re-planned carry first rises this high (m, in this many steps) with the tool as measured.
    carry_raise_m: float = 0.06
    carry_raise_steps: int = 5
    #: A displacement below both of these leaves the plan as it is (m, deg).
    min_translation: float = 0.001
    min_rotation_deg: float = 0.5
    #: The object–object segments (request names) whose held tool is looked at before them (the task's
    #: :meth:`~h2a_drake.tasks.base.Task.in_hand_looks`).
    looks: tuple[str, ...] = ()
    #: Segments (request names) looked at once more where the TCP is ``second_look_distance`` from where the
    #: segment ends: the tool keeps turning in a pinch as it goes (HangMugTree's mug another 5° over the
    #: hang's 5 s), and the last centimetres onto the target are what must be right.
    second_look: tuple[str, ...] = ()
    second_look_distance: float = 0.06
    #: Segment name -> a point of its tool (in the tool's catalogue frame) that the re-aim keeps where it was
    #: planned by translating the hand alone (HangMugTree: the handle's hole). Elsewhere the hand is re-aimed
    #: by the whole displacement (position and orientation).
    anchors: dict = dc.field(default_factory=dict)
    #: A re-aimed waypoint where the tool meets its target (the segment's settling tail) that IK misses by
    #: more than this is a failed correction (m, deg); elsewhere (the way to the target, the release) the
    #: approach tolerance.
    ik_tolerance_m: float = 0.002
    ik_tolerance_deg: float = 1.0
    approach_tolerance_m: float = 0.015
    approach_tolerance_deg: float = 5.0
    #: The optimiser's parameters (world, timing, robot and base) the re-aimed phases are planned with.
    planner: KinematicTrajectoryOptimizerParams = dc.field(default_factory=KinematicTrajectoryOptimizerParams)
    #: The finger opening of the robot model whose spheres filter the robot's own points (None: the default).
    finger_width: float | None = None
    depth_min: float = 0.1
    depth_max: float = 3.0
    #: Observed points up to this high above perception's table plane are the table's, not the tool's (m).
    table_clearance: float = 0.01


@dc.dataclass
class _State:
    plan: PlanResult | None  # the current plan once an event has run (None: the input's, with its holds)
    reports: list
    done: int  # how many holds have been processed
    requests: list | None = None  # the requests ``plan`` is of, once re-aimed (None: the input's)
    #: tool -> (X_EO (4,4) where it sits in the hand, its planning cloud (N,3) in E), as last measured.
    held: dict = dc.field(default_factory=dict)


def is_carry(request) -> bool:
    """A carry of a held tool (``carry_<tool>``: from its lift to where its object–object segment starts)."""
    return bool(request.attached) and request.robot_exclude is None and request.name.startswith(CARRY_PREFIX)


def observe_segments(requests, looks: tuple[str, ...]) -> list:
    """The requests an observation precedes: object–object segments (they carry a tool and keep the robot
    itself off their target) named in ``looks`` (or the part of one after its second look), and carries
    named there (the tool just lifted)."""
    return [r for r in requests if r.attached and r.name.removesuffix(FINAL_SUFFIX) in looks
            and ((r.robot_exclude is not None and r.kind == "interaction") or is_carry(r))]


def with_holds(plan: PlanResult, requests, dwell_s: float, looks: tuple[str, ...]) -> PlanResult:
    """``plan`` with an ``observe_<tool>`` hold of ``dwell_s`` before the first phase of every object–object
    segment of ``requests`` named in ``looks`` that has none yet (a failed plan is returned as it is)."""
    if not plan.success or dwell_s <= 0:
        return plan
    phases = list(plan.phases)
    for r in observe_segments(requests, looks):
        names = [p.name for p in phases]
        i = next((k for k, n in enumerate(names) if n in (r.name, f"{r.name}.approach")), None)
        if i is None or i == 0 or names[i - 1].startswith(OBSERVE_PREFIX) or names[i - 1] == f"{r.name}{RAISE_SUFFIX}":
            continue  # the first phase, or looked at already (a re-planned carry rises from its hold first)
        prev = phases[i - 1]
        q = np.asarray(prev.q[-1], float)
        phases.insert(i, PhasePlan(f"{OBSERVE_PREFIX}{r.attached}", np.array([0.0, dwell_s]), np.stack([q, q]),
                                   prev.hand_width, "hold", prev.min_distance_m))
    return dc.replace(plan, phases=phases)


class InHandCorrection(LeafSystem):
    """See the module docstring."""

    def __init__(self, params: InHandCorrectionParams | None = None):
        super().__init__()
        from h2a_drake.planning.distance_field import self_filter_model
        from h2a_drake.robots.kinds import robot_dof
        from h2a_drake.systems.point_cloud_perception import declare_camera_inputs

        self._params = p = params or InHandCorrectionParams()
        kto = p.planner
        self._dof = robot_dof(kto.robot)
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(PlanResult(False, "", [])))
        self._request = self.DeclareAbstractInputPort("plan_request", AbstractValue.Make([]))
        self._alternatives = self.DeclareAbstractInputPort("plan_alternatives", AbstractValue.Make([]))
        self._scene = self.DeclareAbstractInputPort("scene_cloud", AbstractValue.Make(PointCloud()))
        self._objects = self.DeclareAbstractInputPort("object_clouds", AbstractValue.Make({}))
        from h2a_drake.planning.perception import PerceptionResult

        self._perception = self.DeclareAbstractInputPort(
            "perception", AbstractValue.Make(PerceptionResult(np.zeros((0, 3)), None, {}, np.zeros((0, 3)))))
        self._cams = declare_camera_inputs(self, p.camera_names, rgb=False) if p.enabled else []
        self._state = self.DeclareVectorInputPort("arm.state_estimated", 2 * self._dof)
        self._index = self.DeclareAbstractState(AbstractValue.Make(_State(None, [], 0)))
        # Recomputed when the optimiser's plan, the requests or the state change, not at every step.
        self.DeclareAbstractOutputPort(
            "plan", lambda: AbstractValue.Make(PlanResult(False, "", [])), self._CalcPlan,
            prerequisites_of_calc={self._plan.ticket(), self._request.ticket(), self._alternatives.ticket(),
                                   self.abstract_state_ticket(self._index)})
        self.DeclareAbstractOutputPort("corrections", lambda: AbstractValue.Make([]),
                                       lambda c, o: o.set_value(list(self._get(c).reports)),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._index)})
        self.DeclareForcedUnrestrictedUpdateEvent(self._Correct)
        if p.enabled:
            from h2a_drake.assets.objects import sample_points, symmetry_axis

            self._kin, self._spheres = self_filter_model(kto.robot, kto.X_WBase(), p.finger_width)
            # The tools' catalogue surfaces, in their frames (as perception's model points).
            self._models = {name: sample_points(model, p.model_points, seed=0) for name, model in p.objects}
            self._axes = {name: symmetry_axis(model) for name, model in p.objects}

    # -- ports ------------------------------------------------------------------------------------------
    def _get(self, context) -> _State:
        return context.get_abstract_state(int(self._index)).get_value()

    def _current(self, context) -> PlanResult:
        s = self._get(context)
        if s.plan is not None:
            return s.plan
        plan = self._plan.Eval(context)
        if not self._params.enabled:
            return plan
        return with_holds(plan, self._requests(context, plan), self._params.dwell_s, self._params.looks)

    def _CalcPlan(self, context, output):
        output.set_value(self._current(context))

    def _requests(self, context, plan: PlanResult) -> list:
        """The requests of the composition the optimiser planned (its ``candidate``)."""
        if plan.candidate == 0:
            return list(self._request.Eval(context))
        alternatives = self._alternatives.Eval(context) if self._alternatives.HasValue(context) else []
        return list(alternatives[plan.candidate - 1]) if plan.candidate - 1 < len(alternatives) else []

    def observation_times(self, context, hand_open_width: float) -> list[float]:
        """When (s from the plan's start) the trial loop should force the event: ``observe_after_s`` into each
        hold of the current plan not yet processed."""
        from h2a_drake.execution.plan import plan_from_phases

        if not self._params.enabled:
            return []
        plan = self.GetOutputPort("plan").Eval(context)  # cached: the same until the plan or the state changes
        if not plan.success:
            return []
        t, out = 0.0, []
        for seg in plan_from_phases(plan, hand_open_width).segments:
            if seg.name.startswith(OBSERVE_PREFIX):
                out.append(t + min(self._params.observe_after_s, seg.duration))
            t += seg.duration
        return out[self._get(context).done:]

    # -- the event ------------------------------------------------------------------------------------
    def _Correct(self, context, state) -> EventStatus:
        s = self._get(context)
        plan = self._current(context)
        report, new = {}, None
        if self._params.enabled and plan.success:
            t0 = time.perf_counter()
            try:
                report, new = self._correct(context, plan, s)
            except H2AError as e:
                report = {"corrected": False, "reason": str(e)}
            report["wall_time_s"] = round(time.perf_counter() - t0, 3)
        new = new or dc.replace(s, plan=plan)
        state.get_mutable_abstract_state(int(self._index)).set_value(
            dc.replace(new, reports=[*s.reports, report] if report else list(s.reports), done=s.done + 1))
        return EventStatus.Succeeded()

    def _correct(self, context, plan: PlanResult, s: _State) -> tuple[dict, _State | None]:
        """(report, the new state or None where the plan stands) for the hold ``s.done``."""
        from h2a_drake.planning.kinematics import ik_dls, pose_error
        from h2a_drake.planning.phases import WorldCache, plan_phases
        from h2a_drake.systems.point_cloud_perception import camera_clouds

        p = self._params
        holds = [i for i, ph in enumerate(plan.phases) if ph.name.startswith(OBSERVE_PREFIX)]
        if s.done >= len(holds):
            return {"corrected": False, "reason": f"no hold #{s.done + 1} in the plan"}, None
        i = holds[s.done]
        tool = plan.phases[i].name[len(OBSERVE_PREFIX):]
        report = {"tool": tool, "hold": plan.phases[i].name, "corrected": False}
        requests = s.requests if s.requests is not None else self._requests(context, plan)
        nxt = plan.phases[i + 1].name if i + 1 < len(plan.phases) else ""
        seg = next((j for j, r in enumerate(requests) if r.attached == tool
                    and (r.robot_exclude is not None or is_carry(r)) and nxt in (r.name, f"{r.name}.approach")), None)
        if seg is None:
            return {**report, "reason": f"no object-object segment or carry of {tool!r} follows the hold"}, None
        carry = is_carry(requests[seg])
        objects = {k: cloud_points(v) for k, v in self._objects.Eval(context).items()}
        if tool not in self._models or tool not in objects:
            raise H2AError(f"no catalogue model or planning cloud of the held {tool!r} (have {sorted(self._models)})")
        held = dict(s.held)
        if tool not in held:  # the first look: the tool as perceived, carried from the grasp waypoint
            first = next((j for j, r in enumerate(requests) if r.attached == tool), None)
            grasped = next((ph for ph in plan.phases if first is not None and ph.name == requests[first].name), None)
            seen = self._perception.Eval(context).objects.get(tool)
            if grasped is None or seen is None:
                raise H2AError(f"the plan's phases or the perception do not describe how {tool!r} was grasped")
            X_WE_grasp = self._kin.tcp_pose(np.asarray(grasped.q[0], float)[None])[0]
            X_EW = np.linalg.inv(X_WE_grasp)
            held[tool] = (X_EW @ seen.X_WO, objects[tool] @ X_EW[:3, :3].T + X_EW[:3, 3])
        X_EO, P_E = held[tool]
        # 1. Measure.
        q_now = np.asarray(self._state.Eval(context))[:self._dof]
        X_WE_now = self._kin.tcp_pose(q_now[None])[0]
        X_exp = X_WE_now @ X_EO
        points = np.vstack([c[0] for c in camera_clouds(self._cams, context, p.depth_min, p.depth_max)])
        table = self._perception.Eval(context).table
        if table is not None:  # a tool held low (a bowl carried onto a plate) has the table within reach
            from h2a_drake.planning.perception import above_table

            points = points[above_table(points, table, p.table_clearance)]
        spheres = (self._spheres.centres(self._kin.link_poses(q_now[None]))[0], self._spheres.r)
        est = estimate_held_pose(points, self._models[tool], X_exp, spheres, p.carry_estimate if carry else p.estimate,
                                 symmetry_axis_O=self._axes.get(tool), X_W_pivot=X_WE_now)
        report["estimate"] = est.to_json()
        if est.lost:
            # The rest of the plan would carry nothing: it ends with the hold, and the trial says why.
            stopped = dc.replace(plan, phases=list(plan.phases[:i + 1]))
            return {**report, "lost": True, "reason": f"the {tool} left the hand before {nxt}: "
                                                      f"{est.reason}"}, dc.replace(s, plan=stopped)
        if not est.ok:
            return {**report, "reason": f"the held {tool} was not measured: {est.reason}"}, None
        dp, dr = est.correction
        report["correction_cm"], report["correction_deg"] = round(100 * dp, 2), round(dr, 2)
        if dp < p.min_translation and dr < p.min_rotation_deg and requests[seg].name not in p.second_look:
            return {**report, "reason": "negligible displacement"}, None
        delta_E = hand_displacement(X_WE_now, est.X_WO, X_exp)
        if carry:
            spliced, why = self._replan_carry(context, plan, i, requests[seg], X_WE_now, P_E, delta_E, objects)
            if spliced is None:
                return {**report, "reason": why}, None
            held[tool] = (delta_E @ X_EO, P_E @ delta_E[:3, :3].T + delta_E[:3, 3])
            spliced = with_holds(spliced, requests, p.dwell_s, p.looks)
            return {**report, "corrected": True, "reason": "ok"}, dc.replace(s, plan=spliced, requests=requests,
                                                                              held=held)
        aim = delta_E
        anchor = p.anchors.get(requests[seg].name.removesuffix(FINAL_SUFFIX))
        if anchor is not None:
            # Keep the hand's orientation and move the anchor point (the handle's hole) back where it was
            # planned: a re-aim that turns the hand about the pinch's axis turns the tool less than the hand
            # (it pivots there), and gravity turns it back.
            p_E = X_EO[:3, :3] @ np.asarray(anchor, float) + X_EO[:3, 3]
            aim = np.eye(4)
            aim[:3, 3] = delta_E[:3, :3] @ p_E + delta_E[:3, 3] - p_E
            report["anchor_shift_cm"] = round(100 * float(np.linalg.norm(aim[:3, 3])), 2)
        # 2. Re-aim the segment and the release after it.
        end = seg + 1
        while end < len(requests) and requests[end].attached == tool:
            end += 1
        end = min(end + 1, len(requests))  # the release that lets go of it
        aimed = []
        for r in requests[seg:end]:
            X = retarget(self._kin.tcp_pose(r.waypoints), aim)
            Q, _ = ik_dls(self._kin, X, r.waypoints, iterations=80, joint_weights=self._kin.joint_weights)
            e, _ = pose_error(self._kin.tcp_pose(Q), X)
            miss_m, miss_deg = np.linalg.norm(e[:, 3:], axis=1), np.degrees(np.linalg.norm(e[:, :3], axis=1))
            # Tight where the tool meets its target (the segment's settling tail on), loose on the way there
            # and on the way back (a plan's first hang waypoints stood at the arm's reach: 7 mm more was not
            # there, and the handle is far from the branch at that point).
            tight = np.zeros(len(Q), bool)
            if r is requests[seg]:
                tight[max(r.robot_check_until if r.robot_check_until is not None else len(Q) // 2, 0):] = True
            missed = np.where(tight, miss_m > p.ik_tolerance_m, miss_m > p.approach_tolerance_m) | \
                np.where(tight, miss_deg > p.ik_tolerance_deg, miss_deg > p.approach_tolerance_deg)
            if missed.any():
                return {**report, "reason": f"IK misses a re-aimed waypoint of {r.name} by {1e3 * miss_m.max():.1f} "
                                            f"mm / {miss_deg.max():.1f} deg"}, None
            aimed.append(dc.replace(r, waypoints=Q, fallback=None))
        aimed = self._split_for_second_look(aimed)
        # The hold's configuration starts the segment's path: the step onto the re-aimed waypoints is planned
        # in the segment's world (where the tool may near its target), not as a free-space approach in which
        # the target is an obstacle (after a second look the mug is a few cm from the branch).
        q_hold = np.asarray(plan.phases[i].q[-1], float)
        head = aimed[0]
        aimed[0] = dc.replace(head, waypoints=np.vstack([q_hold[None], head.waypoints]),
                              robot_check_until=None if head.robot_check_until is None else head.robot_check_until + 1)
        # 3. Plan them and the rest from the hold, the tool riding where it was measured.
        P_E = P_E @ delta_E[:3, :3].T + delta_E[:3, 3]
        kto = p.planner
        cache = WorldCache(cloud_points(self._scene.Eval(context)), objects, kto.world, kto.X_WBase(), robot=kto.robot)
        rest = plan_phases(cache, q_hold, aimed + list(requests[end:]), kto.trajopt, grasp={tool: P_E})
        if not rest.success:
            return {**report, "reason": f"the re-aimed plan failed: {rest.reason}"}, None
        requests = list(requests[:seg]) + aimed + list(requests[end:])
        spliced = with_holds(dc.replace(plan, phases=list(plan.phases[:i + 1]) + list(rest.phases)), requests,
                             p.dwell_s, p.looks)
        held[tool] = (delta_E @ X_EO, P_E)
        return {**report, "corrected": True, "reason": "ok"}, dc.replace(s, plan=spliced, requests=requests, held=held)

    def _replan_carry(self, context, plan: PlanResult, i: int, r, X_WE_now: np.ndarray, P_E: np.ndarray,
                      delta_E: np.ndarray, objects: dict) -> tuple[PlanResult | None, str]:
        """``plan`` with the carry ``r`` after hold ``i`` planned again from the hold, or (None, why not).

        Nothing is re-aimed. First straight up by ``carry_raise_m`` with the tool's cloud where it was measured
        (a swung bowl's low rim is at the table), then to where the carry was to end, clear of the tool where it
        hangs and where it may swing to on the way (:func:`~h2a_drake.planning.in_hand.swing_envelope`). The
        phases after the carry stand: the tool settles on its target as planned (a bowl released tilted drops
        level onto the plate, where a plan with the tilted bowl would call its low rim into the table)."""
        from h2a_drake.planning.kinematics import ik_dls, pose_error
        from h2a_drake.planning.phases import WorldCache, plan_phases

        p, kto = self._params, self._params.planner
        q_hold = np.asarray(plan.phases[i].q[-1], float)
        up = X_WE_now[None].repeat(p.carry_raise_steps, axis=0)
        up[:, 2, 3] += np.linspace(0.0, p.carry_raise_m, p.carry_raise_steps + 1)[1:]
        Q_up, _ = ik_dls(self._kin, up, np.repeat(q_hold[None], len(up), axis=0), iterations=80,
                         joint_weights=self._kin.joint_weights)
        e, _ = pose_error(self._kin.tcp_pose(Q_up), up)
        if np.linalg.norm(e[:, 3:], axis=1).max() > p.approach_tolerance_m:
            return None, "IK misses the raise before the re-planned carry"
        cache = WorldCache(cloud_points(self._scene.Eval(context)), objects, kto.world, kto.X_WBase(),
                           robot=kto.robot)
        raise_ = dc.replace(r, name=f"{r.name}{RAISE_SUFFIX}", kind="interaction",
                            waypoints=np.vstack([q_hold[None], Q_up]), fallback=None)
        redone = plan_phases(cache, q_hold, [raise_], kto.trajopt,
                             grasp={r.attached: P_E @ delta_E[:3, :3].T + delta_E[:3, 3]})
        if redone.success:
            free = r if r.kind == "free" else (r.fallback or dc.replace(r, kind="free", waypoints=r.waypoints[-1:]))
            carried = plan_phases(cache, Q_up[-1], [dc.replace(free, fallback=None)], kto.trajopt,
                                  grasp={r.attached: swing_envelope(P_E, delta_E, p.carry_swing_margin_deg)})
            redone = dc.replace(carried, phases=list(redone.phases) + list(carried.phases))
        if not redone.success:
            return None, f"the re-planned carry failed: {redone.reason}"
        after = i + 1
        while after < len(plan.phases) and plan.phases[after].name in (r.name, f"{r.name}.approach"):
            after += 1
        if np.max(np.abs(np.asarray(redone.phases[-1].q[-1], float) - plan.phases[after - 1].q[-1])) > 1e-6:
            return None, "the re-planned carry ends elsewhere than the planned one"
        return dc.replace(plan, phases=list(plan.phases[:i + 1]) + list(redone.phases) + list(plan.phases[after:])), ""

    def _split_for_second_look(self, aimed: list) -> list:
        """The first re-aimed request, if it is a segment named in ``second_look``, in two: up to the last
        waypoint where the TCP is still ``second_look_distance`` from where the segment ends, and the rest
        (``<name>_final``), so that a hold (another look) comes between them."""
        p = self._params
        r = aimed[0]
        if r.name not in p.second_look or len(r.waypoints) < 4:
            return aimed
        X = self._kin.tcp_pose(r.waypoints)
        far = np.flatnonzero(np.linalg.norm(X[:, :3, 3] - X[-1, :3, 3], axis=1) >= p.second_look_distance)
        if len(far) == 0 or far[-1] < 1 or far[-1] >= len(X) - 2:
            return aimed
        c = int(far[-1])
        until = r.robot_check_until
        head = dc.replace(r, waypoints=r.waypoints[:c + 1], robot_check_until=None)
        tail = dc.replace(r, name=f"{r.name}{FINAL_SUFFIX}", waypoints=r.waypoints[c:],
                          robot_check_until=None if until is None else max(until - c, 0))
        return [head, tail, *aimed[1:]]
