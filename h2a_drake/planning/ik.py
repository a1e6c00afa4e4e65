"""Inverse kinematics of the robot's end-effector (the hand's TCP frame) with Drake's InverseKinematics.

:func:`make_planning_model` builds a robot-only planning plant: the Panda (default, 7 arm joints) or TIAGo
(``robot="tiago"``: base x, y, yaw, torso lift and 7 arm joints, see :mod:`h2a_drake.robots.tiago`). The
planned joints are ``PlanningModel.arm_q_indices`` in either case.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import Solve


ROBOT_KINDS = ("panda", "tiago")


@dc.dataclass
class PlanningModel:
    """A robot-only continuous plant (arm + hand) with its own SceneGraph, used for IK and planning.

    ``context`` is the plant's context inside ``diagram_context``, so that Drake's distance queries (and IK's
    minimum-distance constraints) see the robot's collision geometry with the SRDF filters applied.
    ``handles`` is what the robot's ``add_*`` returned (``PandaHandles``, ``TiagoHandles``; ``panda`` is the
    same object under its original name). ``arm_q_indices`` are the planned joints' indices in the plant's
    position vector, in chain order: the Panda's 7 arm joints; TIAGo's 11 (base x, y, yaw, torso, arm 1..7).
    """

    plant: MultibodyPlant
    context: object
    handles: object  # PandaHandles | TiagoHandles
    ee_frame: object
    arm_q_indices: np.ndarray  # (n,) indices of the planned joints in the plant's position vector
    finger_q_indices: np.ndarray  # (2,)
    diagram: object = None
    diagram_context: object = None
    scene_graph: object = None
    kind: str = "panda"

    @property
    def panda(self):
        """The robot's handles (the field's name before TIAGo existed)."""
        return self.handles

    @property
    def joints(self) -> list:
        """The planned joints, in chain order."""
        joint_of = {j.position_start(): j for j in (self.plant.get_joint(i) for i in self.plant.GetJointIndices())
                    if j.num_positions() == 1}
        return [joint_of[int(i)] for i in self.arm_q_indices]

    def batched_kinematics(self, finger_width: float | None = None):
        """:class:`~h2a_drake.planning.kinematics.BatchedKinematics` of the planned chain, TCP ``ee_frame``,
        every other robot body riding on its chain link, fingers held at ``finger_width`` (default: open)."""
        from h2a_drake.planning.kinematics import BatchedKinematics

        q = self.plant.GetPositions(self.context).copy()
        if finger_width is None:
            q[self.finger_q_indices] = self.plant.GetPositionUpperLimits()[self.finger_q_indices]
        else:
            q[self.finger_q_indices] = 0.5 * finger_width
        joints = self.joints
        chain = {j.child_body().index() for j in joints} | {joints[0].parent_body().index()}
        instances = [m for m in (getattr(self.handles, "instances", None)
                                 or (self.handles.arm, self.handles.hand)) if m is not None]
        extra = [self.plant.get_body(b) for m in instances for b in self.plant.GetBodyIndices(m) if b not in chain]
        return BatchedKinematics.from_joints(self.plant, joints, self.ee_frame, q, extra_bodies=extra)

    def in_self_collision(self, q_arm: np.ndarray, finger_width: float = 0.08, margin: float = 0.0) -> bool:
        """True when the robot at ``q_arm`` has two unfiltered collision geometries closer than ``margin``."""
        q = self.plant.GetPositions(self.context).copy()
        q[self.arm_q_indices] = q_arm
        q[self.finger_q_indices] = 0.5 * finger_width
        self.plant.SetPositions(self.context, q)
        query = self.plant.get_geometry_query_input_port().Eval(self.context)
        if margin <= 0.0:
            return bool(query.HasCollisions())
        pairs = query.ComputeSignedDistancePairwiseClosestPoints(margin)
        return any(p.distance < margin for p in pairs)


def make_planning_model(X_WBase: RigidTransform | None = None, *, robot: str = "panda") -> PlanningModel:
    """The planning model of ``robot`` ("panda", the default, or "tiago") with its base at ``X_WBase``.

    Raises:
        H2AError: an unknown robot kind.
    """
    from pydrake.planning import RobotDiagramBuilder

    from h2a_drake.robots.panda import add_panda, apply_srdf_collision_filters

    if robot == "tiago":
        return make_tiago_planning_model(X_WBase)
    if robot != "panda":
        from h2a_drake.errors import H2AError

        raise H2AError(f"unknown robot kind {robot!r}; known: {', '.join(ROBOT_KINDS)}")

    builder = RobotDiagramBuilder(time_step=0.0)
    plant = builder.plant()
    panda = add_panda(plant, X_WBase if X_WBase is not None else RigidTransform(), with_hand=True)
    apply_srdf_collision_filters(plant, builder.scene_graph(), panda)
    plant.Finalize()
    diagram = builder.Build()
    diagram_context = diagram.CreateDefaultContext()
    context = plant.GetMyMutableContextFromRoot(diagram_context)
    arm_idx = np.array([plant.GetJointByName(n, panda.arm).position_start() for n in panda.arm_joint_names])
    finger_idx = np.array([plant.GetJointByName(n, panda.hand).position_start() for n in panda.finger_joint_names])
    return PlanningModel(plant, context, panda, panda.ee_frame, arm_idx, finger_idx, diagram, diagram_context,
                         diagram.scene_graph())


def make_tiago_planning_model(X_WBase: RigidTransform | None = None) -> PlanningModel:
    """TIAGo's planning model: base (x, y, yaw), torso, arm and the wide gripper, collision filters applied.

    ``X_WBase`` is the pose of tiago_base_origin (the floor under the base); ``arm_q_indices`` are the 11
    chain coordinates in :data:`h2a_drake.robots.tiago.JOINT_NAMES` order.
    """
    from pydrake.planning import RobotDiagramBuilder

    from h2a_drake.robots.tiago import add_tiago

    builder = RobotDiagramBuilder(time_step=0.0)
    plant = builder.plant()
    tiago = add_tiago(plant, builder.scene_graph(), X_WBase if X_WBase is not None else RigidTransform())
    plant.Finalize()
    diagram = builder.Build()
    diagram_context = diagram.CreateDefaultContext()
    context = plant.GetMyMutableContextFromRoot(diagram_context)
    finger_idx = np.array([plant.GetJointByName(n, tiago.hand).position_start() for n in tiago.finger_joint_names])
    q = plant.GetPositions(context)
    q[tiago.q_indices(plant)] = tiago.q_home
    plant.SetPositions(context, q)
    return PlanningModel(plant, context, tiago, tiago.ee_frame, tiago.q_indices(plant), finger_idx, diagram,
                         diagram_context, diagram.scene_graph(), kind="tiago")


def solve_pose_ik(model: PlanningModel, X_WE: RigidTransform, q_seed: np.ndarray, *,
                  pos_tol: float = 1e-3, rot_tol: float = np.deg2rad(1.0), finger_width: float = 0.08,
                  num_restarts: int = 6, q_nominal: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, bool, float]:
    """IK for the TCP pose ``X_WE``; returns (q_arm (n,), success, residual) over ``model.arm_q_indices``.

    Tries ``q_seed`` first, then ``num_restarts`` seeds drawn (deterministically) around ``q_nominal``
    (default: the seed) within the joint limits; the cost keeps the solution near the seed.
    ``residual`` is the position error (m) plus the rotation error (rad) times 0.1 m at the best solution,
    so it is ≈ 0 on reachable poses and grows off the workspace.
    """
    rng = np.random.default_rng(0)
    lower = model.plant.GetPositionLowerLimits()[model.arm_q_indices]
    upper = model.plant.GetPositionUpperLimits()[model.arm_q_indices]
    centre = np.asarray(q_seed if q_nominal is None else q_nominal, float)
    best = None
    seeds = [np.asarray(q_seed, float)]
    for i in range(num_restarts):
        spread = 0.5 + 0.5 * i
        seeds.append(np.clip(centre + rng.normal(0.0, spread, len(centre)), lower + 1e-3, upper - 1e-3))
    for seed in seeds:
        q, ok, residual = _solve_pose_ik_once(model, X_WE, seed, np.asarray(q_seed, float), pos_tol, rot_tol,
                                              finger_width)
        if best is None or (ok and not best[1]) or (ok == best[1] and residual < best[2]):
            best = (q, ok, residual)
        if ok:
            break
    return best


def _solve_pose_ik_once(model, X_WE, q_init, q_cost, pos_tol, rot_tol, finger_width, self_collision_margin=0.005):
    plant = model.plant
    ik = InverseKinematics(plant, model.context, with_joint_limits=True)
    if self_collision_margin is not None:
        ik.AddMinimumDistanceLowerBoundConstraint(self_collision_margin)
    q = ik.q()
    prog = ik.get_mutable_prog()
    p = X_WE.translation()
    ik.AddPositionConstraint(model.ee_frame, np.zeros(3), plant.world_frame(), p - pos_tol, p + pos_tol)
    ik.AddOrientationConstraint(model.ee_frame, RigidTransform().rotation(), plant.world_frame(),
                                X_WE.rotation(), rot_tol)
    q0 = plant.GetPositions(model.context).copy()
    q0[model.finger_q_indices] = 0.5 * finger_width
    for i in model.finger_q_indices:
        prog.AddBoundingBoxConstraint(q0[i], q0[i], q[i])
    q_ref = q0.copy()
    q_ref[model.arm_q_indices] = q_cost
    prog.AddQuadraticErrorCost(np.eye(len(q0)) * 1.0, q_ref, q)
    q_start = q0.copy()
    q_start[model.arm_q_indices] = q_init
    prog.SetInitialGuess(q, q_start)
    result = Solve(prog)
    q_sol = result.GetSolution(q)
    plant.SetPositions(model.context, q_sol)
    X = plant.CalcRelativeTransform(model.context, plant.world_frame(), model.ee_frame)
    residual = float(np.linalg.norm(X.translation() - p)
                     + 0.1 * abs(X.rotation().multiply(X_WE.rotation().inverse()).ToAngleAxis().angle()))
    return q_sol[model.arm_q_indices], bool(result.is_success()), residual


def forward_kinematics(model: PlanningModel, q_arm: np.ndarray) -> RigidTransform:
    q = model.plant.GetPositions(model.context).copy()
    q[model.arm_q_indices] = q_arm
    model.plant.SetPositions(model.context, q)
    return model.plant.CalcRelativeTransform(model.context, model.plant.world_frame(), model.ee_frame)
