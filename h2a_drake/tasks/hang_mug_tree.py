"""HangMugTree: grasp a mug and hang it by its handle on a branch of a mug tree.

The tree (object ``tree``, a ``mug_tree_*`` model, welded) has 2–4 branches; which one the mug goes on
is chosen at plan time, never by the task. The success predicate reads only the plant's state:

- the mug touches no robot geometry (it was released),
- it touches neither the table nor the floor (and hangs clear above the table),
- some branch threads its handle (the branch axis crosses the handle ring's plane inside the ring's
  hole, between the branch's root and tip),
- the handle touches that branch (the mug hangs by it),
- the mug is at rest (translational and angular speed under thresholds).

The planner must run the simulation at least ``task_params.settle_time_s`` after release (the mug
swings 65–90° after release and comes to rest within ~3.5 s, ``SIM-NOTES`` B). "Touching" is judged
geometrically on the plant's geometry query (signed distance under :data:`TOUCH_DISTANCE`), so the
predicate needs no contact solve and works on a staged state.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant

from h2a_drake.config import Scenario
from h2a_drake.robots.kinds import robot_model_instances
from h2a_drake.tasks.base import TABLE_TOP_Z, TOUCH_DISTANCE, Aperture, Outcome, Phase, PhaseType, Task

#: At rest: speed of the mug's origin (m/s) and angular speed (rad/s) under these.
REST_SPEED = 0.01
REST_ANGULAR_SPEED = 0.1
#: Below this height (m) the mug is taken to have fallen to the floor (0.75 m under the table top).
FLOOR_BELOW_Z = TABLE_TOP_Z - 0.3
#: A mug on the table within this distance (m) and angle (deg) of its initial pose was never moved; the
#: angle also tells an upright mug from a toppled one.
NOT_MOVED_M = 0.01
UPRIGHT_DEG = 10.0


@dc.dataclass(frozen=True)
class Threading:
    """Where a branch's axis crosses a mug handle's ring plane.

    ``s`` is the arc length along the branch from its root (where it leaves the post), ``q_M`` the crossing
    point in the mug frame, ``ring_distance`` its distance from the ring centre in the ring plane, and
    ``threaded`` whether the crossing lies inside the handle's hole and on the branch.
    """

    branch: int
    s: float
    q_M: np.ndarray
    ring_distance: float
    threaded: bool


def handle_outward(mug_info) -> np.ndarray:
    """The horizontal unit vector, in the mug frame, along which the handle's half ring bulges out of the body
    (radially outward through the ring's centre)."""
    c = np.asarray(mug_info.handle_center, float)
    return np.array([c[0], c[1], 0.0]) / max(np.hypot(c[0], c[1]), 1e-9)


def branch_threading(X_WM: RigidTransform, X_WT: RigidTransform, mug_info, tree_info, index: int) -> Threading:
    """Whether branch ``index`` of the tree at ``X_WT`` threads the handle of the mug at ``X_WM``."""
    branch = tree_info.branches[index]
    X_MT = X_WM.inverse().multiply(X_WT)
    c = np.asarray(mug_info.handle_center, float)
    n = np.asarray(mug_info.handle_axis, float)
    root_M = X_MT.multiply(np.asarray(branch.root, float))
    d_M = X_MT.rotation().multiply(np.asarray(branch.direction, float))
    denom = float(d_M @ n)
    if abs(denom) < 1e-6:  # branch parallel to the ring plane: cannot thread it
        return Threading(index, float("nan"), np.full(3, np.nan), float("inf"), False)
    s = float((c - root_M) @ n / denom)
    q = root_M + s * d_M
    rel = q - c
    ring_distance = float(np.linalg.norm(rel - (rel @ n) * n))
    outward = handle_outward(mug_info)
    inside = ring_distance < mug_info.handle_radius and float(rel @ outward) > -mug_info.handle_tube_radius
    on_branch = -0.005 <= s <= branch.length + 0.005
    return Threading(index, s, q, ring_distance, bool(inside and on_branch))


def handle_aperture(model: str) -> Aperture:
    """The free hole of a mug model's handle, in the mug's body frame (see :class:`Aperture`)."""
    from h2a_drake.assets.objects import object_info
    from h2a_drake.planning.perception import PerceptionParams

    info = object_info(model)
    voxel = PerceptionParams.voxel  # the scene clouds' cell: the slab is this much thicker than the tube
    c = np.asarray(info.handle_center, float)
    outward = handle_outward(info)
    return Aperture(center=tuple(float(v) for v in c), axis=tuple(float(v) for v in info.handle_axis),
                    radius=float(info.handle_radius - info.handle_tube_radius),
                    half_thickness=float(info.handle_tube_radius + voxel),
                    rim=float(2 * info.handle_tube_radius), side=tuple(float(v) for v in outward),
                    side_offset=float(info.outer_radius - np.hypot(c[0], c[1])),
                    body_radius=float(info.outer_radius), body_height=float(info.rim_height))


def _is_capsule(shape) -> bool:
    from pydrake.geometry import Capsule

    return isinstance(shape, Capsule)


class HangMugTree(Task):
    name = "hang_mug_tree"
    skeleton = (
        Phase("reach", PhaseType.FREE),
        Phase("grasp", PhaseType.AGENT_OBJECT, ("mug",)),
        Phase("hang", PhaseType.OBJECT_OBJECT, ("mug", "tree")),
    )
    tool = "mug"
    target = "tree"

    def in_hand_looks(self) -> tuple[str, ...]:
        """The hang: the mug turns 5–10° in the two-finger pinch between closing and the end of the carry, and
        the handle's hole leaves ~7 mm of play about a branch; the mug's registration is good to ~1 mm."""
        return ("hang",)

    def second_look(self) -> tuple[str, ...]:
        """The hang: the mug keeps turning in the pinch on its way (another 5° over the hang's 5 s after the
        look before it, OOD seed 101), and the handle's last centimetres onto the branch must be right."""
        return ("hang",)

    def apertures(self, scenario: Scenario) -> dict[str, Aperture]:
        """The hang ends with a branch through the handle: the hole between the half ring and the mug's body,
        from the catalogue model that perception fits (a slab one voxel thicker than the ring's tube, so
        that the observed branch's 5 mm cells fall in it), the ring's tube its rim."""
        return {"hang": handle_aperture(scenario.object(self.tool).model)}

    # ---- geometry helpers -----------------------------------------------------------------------------
    @staticmethod
    def _body(plant: MultibodyPlant, name: str):
        return plant.GetBodyByName("body", plant.GetModelInstanceByName(name))

    def _min_distances(self, plant: MultibodyPlant, plant_context, mug_body) -> dict[str, float]:
        """Smallest signed distance (m, capped at TOUCH_DISTANCE·5) from the mug to each kind of thing:
        ``robot``, ``table`` (world geometry named table), ``floor``, ``tree``, ``handle_tree`` (the mug's
        handle capsules to the tree's branch capsules) and ``other`` (any other object)."""
        query = plant.get_geometry_query_input_port().Eval(plant_context)
        inspector = query.inspector()
        mug_ids = set(plant.GetCollisionGeometriesForBody(mug_body))
        tree_body = self._body(plant, self.target)
        cap = 5 * TOUCH_DISTANCE
        out = {k: cap for k in ("robot", "table", "floor", "tree", "handle_tree", "other")}
        robot_instances = robot_model_instances(plant)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(cap):
            a, b = pair.id_A, pair.id_B
            if a in mug_ids and b in mug_ids:
                continue
            if b in mug_ids:
                a, b = b, a
            elif a not in mug_ids:
                continue
            other = plant.GetBodyFromFrameId(inspector.GetFrameId(b))
            if other.index() == plant.world_body().index():
                name = inspector.GetName(b)
                kind = "floor" if name.endswith("floor") else "table" if name.endswith("table") else "other"
            elif other.model_instance() in robot_instances:
                kind = "robot"
            elif other.index() == tree_body.index():
                kind = "tree"
            else:
                kind = "other"
            out[kind] = min(out[kind], pair.distance)
            # The handle is the mug's only capsule chain, the branches the tree's only capsules.
            if kind == "tree" and _is_capsule(inspector.GetShape(a)) and _is_capsule(inspector.GetShape(b)):
                out["handle_tree"] = min(out["handle_tree"], pair.distance)
        return out

    # ---- success --------------------------------------------------------------------------------------
    def check_success(self, plant: MultibodyPlant, plant_context, scenario: Scenario) -> Outcome:
        from h2a_drake.assets.objects import object_info, sample_points

        mug_info = object_info(scenario.object(self.tool).model)
        tree_info = object_info(scenario.object(self.target).model)
        mug = self._body(plant, self.tool)
        X_WM = mug.EvalPoseInWorld(plant_context)
        X_WT = self._body(plant, self.target).EvalPoseInWorld(plant_context)
        V = mug.EvalSpatialVelocityInWorld(plant_context)
        speed = float(np.linalg.norm(V.translational()))
        angular_speed = float(np.linalg.norm(V.rotational()))
        p_WM = X_WM.translation()
        lowest = float(X_WM.multiply(sample_points(mug_info.name, 400, seed=0).T)[2].min())
        tilt = float(np.degrees(np.arccos(np.clip(X_WM.rotation().matrix()[2, 2], -1.0, 1.0))))
        dist = self._min_distances(plant, plant_context, mug)
        threads = [branch_threading(X_WM, X_WT, mug_info, tree_info, i) for i in range(len(tree_info.branches))]
        best = min(threads, key=lambda t: (not t.threaded, t.ring_distance))
        details = {
            "mug_position": [round(float(v), 4) for v in p_WM],
            "tilt_deg": round(tilt, 1),
            "lowest_z": round(lowest, 4),
            "speed": speed,
            "angular_speed": angular_speed,
            "branch": int(best.branch),
            "s_on_branch": None if np.isnan(best.s) else round(best.s, 4),
            "threaded": bool(best.threaded),
            "distances": {k: round(float(v), 4) for k, v in dist.items()},
        }
        touch = TOUCH_DISTANCE
        if dist["robot"] < touch:
            return Outcome(False, "still_held: the mug touches the robot", details)
        if p_WM[2] < FLOOR_BELOW_Z or dist["floor"] < touch:
            return Outcome(False, "fell_on_floor", details)
        if dist["table"] < touch or lowest < TABLE_TOP_Z + touch:
            # The trial's initial pose is the plant's default pose of the mug (MakeStation sets it).
            X_WM0 = plant.GetDefaultFloatingBaseBodyPose(mug)
            moved = float(np.linalg.norm(p_WM - X_WM0.translation()))
            turned = float(np.degrees(X_WM0.rotation().inverse().multiply(X_WM.rotation()).ToAngleAxis().angle()))
            details["moved_from_start"] = round(moved, 4)
            if moved < NOT_MOVED_M and turned < UPRIGHT_DEG:
                return Outcome(False, "never_grasped: the mug is still where it started", details)
            if tilt < UPRIGHT_DEG:
                return Outcome(False, "fell_on_table: the mug stands on the table away from its start", details)
            return Outcome(False, "fell_on_table: the mug lies on the table", details)
        if not best.threaded:
            return Outcome(False, "not_on_branch: no branch threads the handle", details)
        if dist["handle_tree"] >= touch:
            return Outcome(False, "not_hanging_by_handle: the handle does not touch the branch", details)
        if speed > REST_SPEED or angular_speed > REST_ANGULAR_SPEED:
            return Outcome(False, f"still_moving: {speed:.3f} m/s, {angular_speed:.2f} rad/s", details)
        return Outcome(True, "success", details)
