"""What a task is: its scene additions, skeleton, per-trial randomisation and success predicate.

A task states what is to be done, never how it is planned. The planner (privileged or learned) reads the
skeleton and the scene; the success predicate reads only the simulated plant's state (ground truth).
"""

from __future__ import annotations

import abc
import dataclasses as dc
import enum

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from h2a_drake.config import ObjectPlacement, Scenario


class PhaseType(str, enum.Enum):
    FREE = "free"
    AGENT_OBJECT = "agent_object"
    OBJECT_OBJECT = "object_object"


@dc.dataclass(frozen=True)
class Phase:
    """One phase ``s^k = <a^k, O^k>`` of the paper's task skeleton.

    ``objects`` names scenario objects: for agent–object phases the tool; for object–object phases
    ``(tool, target)``; empty for free-space motion. A target given as ``"tree.branch*"`` means the branch
    is chosen at plan time.
    """

    name: str
    type: PhaseType
    objects: tuple[str, ...] = ()


@dc.dataclass
class Outcome:
    """The verdict of a success predicate. ``reason`` is a short machine-readable code plus detail."""

    success: bool
    reason: str
    details: dict = dc.field(default_factory=dict)

    def to_json(self) -> dict:
        return {"success": bool(self.success), "reason": self.reason, "details": self.details}


TABLE_TOP_Z = 0.0
#: Geometries closer than this (m) count as touching (hydroelastic contact penetrates ~1 mm): the tasks'
#: success checks and the execution's HoldMonitor.
TOUCH_DISTANCE = 0.002


def placement_pose(placement: ObjectPlacement, rng: np.random.Generator | None) -> RigidTransform:
    """The object's bottom-centre pose on the table, with the per-trial randomisation drawn from ``rng``.

    ``rng=None`` gives the nominal pose. Offsets are uniform within ``±randomize_xy_m`` per axis and
    ``±randomize_yaw_deg``.
    """
    x, y, yaw = placement.x, placement.y, np.deg2rad(placement.yaw_deg)
    if rng is not None:
        dx, dy = rng.uniform(-1.0, 1.0, size=2) * placement.randomize_xy_m
        dyaw = rng.uniform(-1.0, 1.0) * np.deg2rad(placement.randomize_yaw_deg)
        x, y, yaw = x + dx, y + dy, yaw + dyaw
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, TABLE_TOP_Z])


@dc.dataclass(frozen=True)
class Aperture:
    """An opening of a tool, in the tool's body (catalogue) frame, that the target must pass through.

    A point is *in* the opening when it lies within ``half_thickness`` of the opening's plane (normal ``axis``
    through ``center``), within ``radius`` of ``center`` in that plane and, where ``side`` is set, on its open
    side: (p − center)·side ≥ ``side_offset`` (a mug's half ring is closed by the mug's body). It is *on the
    rim* (inside the ring that bounds the opening) when, in the same slab and side, it lies between
    ``radius + tolerance`` and ``radius + rim`` of the centre.
    """

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    half_thickness: float
    rim: float = 0.0
    side: tuple[float, float, float] | None = None
    side_offset: float = 0.0
    body_radius: float = 0.0
    body_height: float = 0.0

    def __post_init__(self):
        if not (self.radius > 0.0 and self.half_thickness > 0.0 and self.rim >= 0.0):
            raise ValueError(f"an aperture needs a positive radius and half thickness and a rim >= 0, got "
                             f"{self.radius}, {self.half_thickness}, {self.rim}")
        if not np.isclose(np.linalg.norm(self.axis), 1.0, atol=1e-6):
            raise ValueError(f"aperture axis must be a unit vector, got {self.axis}")
        if self.body_radius < 0.0 or (self.body_radius > 0.0 and self.body_height <= 0.0):
            raise ValueError(f"an aperture's body needs a radius >= 0 and, with a radius, a positive height, got "
                             f"{self.body_radius}, {self.body_height}")

    def classify(self, P: np.ndarray, tolerance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) points in the tool's body frame → (in the opening, on its rim), (...,) bool each."""
        rel = np.asarray(P, float) - np.asarray(self.center, float)
        n = np.asarray(self.axis, float)
        along = rel @ n
        radial = np.linalg.norm(rel - along[..., None] * n, axis=-1)
        slab = np.abs(along) <= self.half_thickness
        if self.side is not None:
            slab &= rel @ np.asarray(self.side, float) >= self.side_offset
        inside = slab & (radial <= self.radius)
        rim = slab & (radial >= self.radius + tolerance) & (radial <= self.radius + self.rim)
        return inside, rim

    def in_body(self, P: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """(..., 3) points in the tool's body frame → (...,) bool: more than ``tolerance`` inside the tool's body
        cylinder (all False without one)."""
        P = np.asarray(P)
        P = P if np.issubdtype(P.dtype, np.floating) else P.astype(float)  # float32 stays float32 (the snap's)
        return self.in_body_xyz(P[..., 0], P[..., 1], P[..., 2], tolerance)

    def in_body_xyz(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """:meth:`in_body` of points given by their coordinates (broadcast together), in their own dtype."""
        r = self.body_radius - tolerance
        shape = np.broadcast_shapes(np.shape(x), np.shape(y), np.shape(z))
        if self.body_radius <= 0.0 or r <= 0.0:
            return np.zeros(shape, bool)
        return (x ** 2 + y ** 2 <= r * r) & (z >= tolerance) & (z <= self.body_height - tolerance)

    def contains(self, P: np.ndarray) -> np.ndarray:
        """(..., 3) points in the tool's body frame → (...,) bool: in the opening."""
        return self.classify(P)[0]


class Task(abc.ABC):
    """Base class of the three simulated tasks."""

    name: str = ""
    skeleton: tuple[Phase, ...] = ()

    def sample_object_poses(self, scenario: Scenario, seed: int | None) -> dict[str, RigidTransform]:
        """Initial world poses ``X_WO`` of every scenario object; reproducible by ``seed``.

        ``seed=None`` gives the nominal layout. Objects are drawn in file order from one generator, with
        a rejection step so that no two objects' footprints overlap.
        """
        from h2a_drake.assets.objects import object_info

        rng = None if seed is None else np.random.default_rng(seed)
        for _ in range(200):
            poses = {o.name: placement_pose(o, rng) for o in scenario.objects}
            if rng is None or self._footprints_clear(scenario, poses, object_info):
                return poses
        raise RuntimeError(f"{scenario.task}/{scenario.variant}: could not draw a collision-free layout")

    @staticmethod
    def _footprints_clear(scenario, poses, object_info) -> bool:
        names = [o.name for o in scenario.objects]
        radius = {}
        for o in scenario.objects:
            info = object_info(o.model)
            radius[o.name] = float(np.linalg.norm(np.maximum(np.abs(info.aabb_min[:2]), np.abs(info.aabb_max[:2]))))
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                pa = poses[a].translation()[:2]
                pb = poses[b].translation()[:2]
                if np.linalg.norm(pa - pb) < 0.85 * (radius[a] + radius[b]):
                    return False
        return True

    def releases(self) -> dict[str, bool]:
        """Whether the tool is released after each object–object phase (default: yes)."""
        return {}

    def in_hand_looks(self) -> tuple[str, ...]:
        """Object–object phases before which the held tool is looked at again and the rest of the plan
        re-aimed by where it sits in the hand (:class:`~h2a_drake.systems.in_hand_correction.InHandCorrection`;
        default: none, the plan executes as planned). A task names those whose tool perception measures well
        in the hand and whose target needs it; a name ``carry_<tool>`` looks right after the lift and plans
        the carry again with the tool where it hangs (nothing re-aimed)."""
        return ()

    def second_look(self) -> tuple[str, ...]:
        """Object–object phases whose held tool is looked at once more near the target, besides the look
        before the phase (:class:`~h2a_drake.systems.in_hand_correction.InHandCorrection`; default: none)."""
        return ()

    def opening_clearance(self, scenario: Scenario) -> dict[str, float]:
        """Agent–object phase name → how far (m) the hand must keep clear above the tool's opening, for a
        tool whose contents must leave it (default: none). The grasp term of S enforces it."""
        return {}

    def apertures(self, scenario: Scenario) -> dict[str, "Aperture"]:
        """Object–object phase name → the tool's opening that the target must pass through where the phase ends
        (default: none), e.g. a mug's handle onto a branch. The aperture term of S enforces it."""
        return {}

    def pour_tilts(self, scenario: Scenario) -> dict[str, float]:
        """Object–object phase name → the least tilt (deg) of the tool's opening from straight up that the phase
        must reach for the tool's contents to leave it (default: none). The pour term of S enforces it."""
        return {}

    def add_extra_models(self, plant: MultibodyPlant, scenario: Scenario) -> None:
        """Bodies a task adds beyond its objects (e.g. the spheres to pour). Called before Finalize."""

    def set_extra_default_poses(self, plant: MultibodyPlant, scenario: Scenario, X_WO: dict[str, RigidTransform],
                                seed: int | None) -> None:
        """Default poses of the extra bodies, given the objects' initial poses. Called after Finalize."""

    @abc.abstractmethod
    def check_success(self, plant: MultibodyPlant, plant_context, scenario: Scenario) -> Outcome:
        """Ground-truth verdict on the plant state at the end of a trial."""
