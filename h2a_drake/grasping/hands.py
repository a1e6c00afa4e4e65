"""Parallel-jaw hands behind one interface, for grasp sampling and Drake verification.

Every hand has a TCP frame E (the paper's end-effector frame): origin midway between the finger pads,
+z the approach direction (out of the palm, towards the object), +y the finger closing axis (the "left"
finger sits at +y·width/2, the "right" one at −y·width/2), +x = y × z. The grasp width is the distance
between the two pad faces, ``0 .. max_width``.

A :class:`Hand` offers

- its numbers: ``name``, ``max_width``, the pad patch (where contacts must lie), the friction of its pads,
  the squeeze force, ``X_EBase`` (pose of its base link in E, for GraspGen's "base link" convention);
- :meth:`Hand.clearance_boxes`: axis-aligned boxes in E that contain the hand's collision geometry at a
  given opening (palm and both fingers), for numpy clearance checks against object points;
- :meth:`Hand.add_to_plant`: the hand added to a MultibodyPlant either free-floating (a 6-DoF chain of
  prismatic x, y, z and revolute z, y, x joints about the TCP, each with a PD-controlled actuator, so that
  a discrete SAP plant tracks a commanded pose trajectory stiffly and stably) or welded; its fingers are
  PD-controlled prismatic joints. It returns a :class:`HandModel` with the frames and joints callers need.

Hands: :class:`PandaHand` (the prepared Franka hand of :mod:`h2a_drake.robots.panda`, 0–8 cm) and
:class:`WideGripper` (a primitive-geometry parallel gripper opening 14 cm, like a Robotiq 2F-140). Get
one by name with :func:`get_hand`; :func:`hand_names` lists them. A new embodiment is a new subclass
registered in ``_HANDS``; callers only see the interface.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    Frame,
    ModelInstanceIndex,
    PdControllerGains,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
    UnitInertia,
)

from h2a_drake.errors import H2AError
from h2a_drake.paths import MODELS_DIR, PACKAGE_NAME

#: Names of the six floating-chain joints, in coordinate order (x, y, z translation in F, then the
#: rotation R_FE = Rz(yaw) · Ry(pitch) · Rx(roll)).
FLOATING_JOINT_SUFFIXES = ("x", "y", "z", "yaw", "pitch", "roll")
_DRAKE_NS = "http://drake.mit.edu"


@dataclass(frozen=True)
class FingerGeometry:
    """Box approximations of a parallel hand's collision geometry, in E (metres).

    palm_lo, palm_hi: the palm's box (fingers excluded). finger_x: half extent of a finger along x;
    finger_thickness: along y, outwards from the pad face at y = ±width/2; finger_z: (lo, hi) along z.
    pad_x: half extent of the contact pad along x; pad_z: (lo, hi) of the pad along z.
    palm_capsule: where the palm's collision geometry is a capsule along y (the Franka hand's cylinder with
    its two end spheres), (half length of its axis, radius, z of its axis) in E, which
    :meth:`Hand.palm_contains` tests exactly instead of the (corner-conservative) box; None: the box.
    """

    palm_lo: tuple[float, float, float]
    palm_hi: tuple[float, float, float]
    finger_x: float
    finger_thickness: float
    finger_z: tuple[float, float]
    pad_x: float
    pad_z: tuple[float, float]
    palm_capsule: tuple[float, float, float] | None = None


@dataclass
class HandModel:
    """What :meth:`Hand.add_to_plant` added.

    Attributes:
        hand: the hand's model instance (base link, fingers; two finger actuators).
        floating: the model instance of the 6-DoF chain (six actuators), or None when welded.
        tcp_frame: frame E, fixed on the base link.
        base_frame: the base link's body frame.
        F_frame: the chain's reference frame (fixed in the world at X_WF); chain coordinates are the pose of E
            in F (zero coordinates: E = F). None when welded.
        finger_joints: the two finger joints (left +y, right −y).
        floating_joints: the six chain joints (see :data:`FLOATING_JOINT_SUFFIXES`), or ().
        bodies: every body the hand added (for collision filters and contact queries).
    """

    hand: ModelInstanceIndex
    floating: ModelInstanceIndex | None
    tcp_frame: Frame
    base_frame: Frame
    F_frame: Frame | None
    finger_joints: tuple
    floating_joints: tuple
    bodies: tuple

    def exclude_self_collisions(self, plant, scene_graph) -> None:
        """No collisions among the hand's own bodies (fingers overlap the coarse palm geometry)."""
        from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

        ids = []
        for body in self.bodies:
            ids += plant.GetCollisionGeometriesForBody(body)
        scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))


class Hand(ABC):
    """A parallel-jaw hand (see the module docstring for frame E and the width)."""

    #: registry name, e.g. "panda".
    name: str
    #: largest opening, m.
    max_width: float
    geometry: FingerGeometry
    #: Coulomb friction of the pads.
    pad_mu: float
    #: hydroelastic modulus of the pads when made compliant, Pa.
    pad_modulus: float = 5.0e6
    #: how far Γ may back a grasp off along its approach to clear the palm of the tool (m; see
    #: :func:`h2a_drake.steering.compose.palm_clearance_shift`). 0: never.
    palm_backoff: float = 0.0
    #: squeeze force per finger that :mod:`~h2a_drake.grasping.verify` commands, N.
    grip_force: float
    finger_kp: float
    finger_kd: float
    #: the finger joints' names in the URDF (left +y, right −y) and their stroke, m.
    finger_joint_names: tuple[str, str]
    finger_stroke: float
    base_link_name: str

    @abstractmethod
    def urdf_text(self) -> str:
        """URDF of the hand (base link + two actuated prismatic fingers), model name = :attr:`name`."""

    @property
    @abstractmethod
    def X_EBase(self) -> np.ndarray:
        """4×4 pose of the base link in E."""

    # -- widths ---------------------------------------------------------------------------------------

    def finger_positions(self, width: float | np.ndarray) -> np.ndarray:
        """Finger joint positions (..., 2) for a symmetric opening ``width`` (may be below zero: a squeeze
        target)."""
        half = 0.5 * np.asarray(width, float)
        return np.stack([half, half], axis=-1)

    def width_from_positions(self, q: np.ndarray) -> float:
        """Opening for finger joint positions (2,)."""
        return float(np.sum(q))

    # -- clearance geometry -------------------------------------------------------------------------------

    def clearance_boxes(self, width: float) -> np.ndarray:
        """(3, 2, 3) boxes [palm, left finger, right finger] as (lo, hi) corners in E at opening ``width``."""
        g = self.geometry
        w2 = 0.5 * float(width)
        left = [(-g.finger_x, w2, g.finger_z[0]), (g.finger_x, w2 + g.finger_thickness, g.finger_z[1])]
        right = [(-g.finger_x, -w2 - g.finger_thickness, g.finger_z[0]), (g.finger_x, -w2, g.finger_z[1])]
        return np.array([[g.palm_lo, g.palm_hi], left, right], float)

    def palm_contains(self, points_E: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(...,) bool: which points (..., 3) in E lie inside the palm's collision geometry grown by
        ``margin`` (its capsule where :attr:`FingerGeometry.palm_capsule` is given, else its box)."""
        g = self.geometry
        P = np.asarray(points_E, float)
        if g.palm_capsule is not None:
            half, radius, zc = g.palm_capsule
            dy = np.maximum(np.abs(P[..., 1]) - half, 0.0)
            return P[..., 0] ** 2 + (P[..., 2] - zc) ** 2 + dy ** 2 < (radius + margin) ** 2
        lo, hi = np.asarray(g.palm_lo) - margin, np.asarray(g.palm_hi) + margin
        return np.all((P > lo) & (P < hi), axis=-1)

    def fingers_contain(self, points_E: np.ndarray, width: float, margin: float = 0.0) -> np.ndarray:
        """(...,) bool: which points (..., 3) in E lie inside either finger's box (:meth:`clearance_boxes`)
        at opening ``width``, grown by ``margin``; the space between the pad faces is not inside."""
        P = np.asarray(points_E, float)
        x, y, z = P[..., 0], P[..., 1], P[..., 2]
        inside = np.zeros(P.shape[:-1], bool)
        for lo, hi in self.clearance_boxes(width)[1:]:
            lo, hi = lo - margin, hi + margin  # per axis: np.all over a last axis of 3 cost twice as much
            inside |= (x > lo[0]) & (x < hi[0]) & (y > lo[1]) & (y < hi[1]) & (z > lo[2]) & (z < hi[2])
        return inside

    def closing_region(self, width: float) -> np.ndarray:
        """(2, 3) box between the pads at opening ``width``: where the object must be to be squeezed."""
        g = self.geometry
        return np.array([(-g.pad_x, -0.5 * width, g.pad_z[0]), (g.pad_x, 0.5 * width, g.pad_z[1])], float)

    # -- plant ---------------------------------------------------------------------------------------------

    def add_to_plant(
        self,
        plant,
        *,
        X_WF: RigidTransform | None = None,
        floating: bool = True,
        prefix: str = "",
        linear_gains: tuple[float, float] = (2.0e4, 300.0),
        angular_gains: tuple[float, float] = (300.0, 4.0),
        compliant_pads: bool = False,
        pad_grid: tuple[int, int] | None = (2, 2),
    ) -> HandModel:
        """Adds the hand to an un-finalized (discrete, SAP) MultibodyPlant.

        Free-floating (default): a chain world → F (fixed at ``X_WF``) → prismatic x, y, z → revolute z, y, x
        → E, where the revolute axes pass through the TCP, so chain coordinates (x, y, z, yaw, pitch, roll)
        are the pose of E in F (R_FE = Rz·Ry·Rx). Each chain joint gets a PD-controlled actuator with
        ``linear_gains`` / ``angular_gains`` (kp, kd); drive it through
        ``plant.get_desired_state_input_port(model.floating)`` with [q(6); v(6)]. Gravity is off for the
        hand and the chain (a compensated robot). Welded (``floating=False``): E is welded to the world at
        ``X_WF``.

        The fingers' actuators get (:attr:`finger_kp`, :attr:`finger_kd`); their desired state port is
        ``plant.get_desired_state_input_port(model.hand)`` with [q_left, q_right, v_left, v_right].
        ``pad_grid`` (nx, nz): each pad box is split into nx × nz tiles (x across, z along the approach),
        so that point contact (one point per geometry pair) touches the object at up to nx·nz points per
        finger and resists the object turning about the closing axis (a single point would not).
        ``compliant_pads``: the pad collision geometries (URDF collision names ending in ``_pad``) become
        compliant hydroelastic (modulus :attr:`pad_modulus`), so that with the ``hydroelastic_with_fallback``
        contact model they touch compliant object parts (the mug's handle) with a patch, and torsional
        friction resists the object turning about the closing axis; other pairs stay point contacts.
        Call :meth:`HandModel.exclude_self_collisions` after Finalize.
        """
        from pydrake.multibody.parsing import Parser

        if plant.is_finalized():
            raise H2AError(f"{self.name}: add_to_plant needs a MultibodyPlant that is not finalized yet")
        X_WF = RigidTransform() if X_WF is None else X_WF
        parser = Parser(plant)
        if not parser.package_map().Contains(PACKAGE_NAME):
            parser.package_map().Add(PACKAGE_NAME, str(MODELS_DIR))
        root = ET.fromstring(self.urdf_text())
        root.set("name", f"{prefix}{self.name}")
        if pad_grid is not None:
            _split_pads(root, *pad_grid)
        if compliant_pads:
            _make_pads_compliant(root, self.pad_modulus)
        # Without the registered prefix ElementTree writes drake:* elements as ns0:*, which Drake ignores.
        ET.register_namespace("drake", _DRAKE_NS)
        (hand,) = parser.AddModelsFromString(ET.tostring(root, encoding="unicode"), "urdf")
        base = plant.GetBodyByName(self.base_link_name, hand)
        X_BaseE = RigidTransform(np.linalg.inv(self.X_EBase))
        tcp = plant.AddFrame(FixedOffsetFrame(f"{prefix}{self.name}_E", base.body_frame(), X_BaseE))
        finger_joints = tuple(plant.GetJointByName(n, hand) for n in self.finger_joint_names)
        for joint in finger_joints:
            _actuator_of(plant, joint).set_controller_gains(PdControllerGains(p=self.finger_kp, d=self.finger_kd))
        plant.set_gravity_enabled(hand, False)
        bodies = [plant.get_body(i) for i in plant.GetBodyIndices(hand)]
        if not floating:
            plant.WeldFrames(plant.world_frame(), tcp, X_WF)
            return HandModel(hand, None, tcp, base.body_frame(), None, finger_joints, (), tuple(bodies))

        chain = plant.AddModelInstance(f"{prefix}{self.name}_floating")
        F = plant.AddFrame(FixedOffsetFrame(f"{prefix}{self.name}_F", plant.world_frame(), X_WF))
        tiny = SpatialInertia(1e-3, np.zeros(3), UnitInertia(1e-4, 1e-4, 1e-4))
        # Six small links (the last welded to E), so that all six joints belong to the chain's instance.
        links = [plant.AddRigidBody(f"{prefix}{self.name}_chain_{s}", chain, tiny) for s in FLOATING_JOINT_SUFFIXES]
        parents = [F] + [b.body_frame() for b in links[:-1]]
        children = [b.body_frame() for b in links]
        plant.WeldFrames(links[-1].body_frame(), tcp, RigidTransform())
        axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0)]
        joints = []
        for i, suffix in enumerate(FLOATING_JOINT_SUFFIXES):
            name = f"{prefix}{self.name}_float_{suffix}"
            if i < 3:
                joint = PrismaticJoint(name, parents[i], children[i], axes[i], -np.inf, np.inf, 0.0)
                gains = linear_gains
            else:
                joint = RevoluteJoint(name, parents[i], children[i], axes[i], 0.0)
                gains = angular_gains
            joint = plant.AddJoint(joint)
            actuator = plant.AddJointActuator(f"{name}_motor", joint)
            actuator.set_controller_gains(PdControllerGains(p=gains[0], d=gains[1]))
            joints.append(joint)
        plant.set_gravity_enabled(chain, False)
        return HandModel(hand, chain, tcp, base.body_frame(), F, finger_joints, tuple(joints), tuple(bodies))


def _split_pads(root: ET.Element, nx: int, nz: int) -> None:
    for link in root.iter("link"):
        for col in list(link.findall("collision")):
            name = str(col.get("name", ""))
            box = col.find("geometry/box")
            if not name.endswith("_pad") or box is None:
                continue
            sx, sy, sz = (float(v) for v in box.get("size").split())
            origin = col.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz") if origin is not None else "0 0 0").split()])
            rpy = origin.get("rpy", "0 0 0") if origin is not None else "0 0 0"
            if any(abs(float(v)) > 1e-9 for v in rpy.split()):
                continue  # only axis-aligned pads are split
            link.remove(col)
            for i in range(nx):
                for k in range(nz):
                    tile = ET.fromstring(ET.tostring(col))
                    tile.set("name", f"{name[:-4]}_{i}{k}_pad")
                    c = xyz + [(i + 0.5) / nx * sx - 0.5 * sx, 0.0, (k + 0.5) / nz * sz - 0.5 * sz]
                    tile.find("origin").set("xyz", " ".join(f"{v:.6g}" for v in c))
                    tile.find("geometry/box").set("size", f"{0.96 * sx / nx:.6g} {sy:.6g} {0.96 * sz / nz:.6g}")
                    link.append(tile)


def _make_pads_compliant(root: ET.Element, modulus: float) -> None:
    ns = "{" + _DRAKE_NS + "}"
    for col in root.iter("collision"):
        if not str(col.get("name", "")).endswith("_pad"):
            continue
        props = col.find(f"{ns}proximity_properties")
        if props is None:
            props = ET.SubElement(col, f"{ns}proximity_properties")
        if props.find(f"{ns}compliant_hydroelastic") is not None:
            continue  # already compliant (the prepared Panda hand's pads)
        ET.SubElement(props, f"{ns}compliant_hydroelastic")
        ET.SubElement(props, f"{ns}hydroelastic_modulus", {"value": f"{modulus:g}"})
        ET.SubElement(props, f"{ns}mesh_resolution_hint", {"value": "0.005"})


def _actuator_of(plant, joint):
    from pydrake.multibody.tree import JointActuatorIndex

    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        if actuator.joint().index() == joint.index():
            return actuator
    raise H2AError(f"joint {joint.name()} has no actuator")


# ----------------------------------------------------------------------------------------------------
# Franka hand


class PandaHand(Hand):
    """The Franka hand prepared by :func:`h2a_drake.robots.panda.prepare_panda` (two independent fingers).

    Clearance boxes enclose ``panda_hand.urdf``'s coarse collision set: the palm cylinder (r 5 cm along y)
    with its two end spheres, and each finger's cylinder + two spheres (r 1.5 cm) and rubber pad.
    """

    name = "panda"
    max_width = 0.08
    # The palm's face is 2.3 cm behind the TCP: a grasp prior that misjudges a tool's height puts it in the rim
    # (PrepareTable OOD's 8 cm bowl: 63 of 64 samples). Backing off up to 2 cm took PrepareTable OOD from 3/6 to 5/6.
    palm_backoff = 0.02
    finger_stroke = 0.04
    pad_mu = 1.0
    grip_force = 35.0
    finger_kp = 1500.0
    finger_kd = 40.0
    finger_joint_names = ("panda_finger_joint1", "panda_finger_joint2")
    base_link_name = "panda_hand"
    TCP_OFFSET = 0.1034  # panda_hand_tcp along panda_hand's z
    geometry = FingerGeometry(
        palm_lo=(-0.05, -0.125, 0.03 - 0.05 - TCP_OFFSET),
        palm_hi=(0.05, 0.125, 0.03 + 0.05 - TCP_OFFSET),
        finger_x=0.015,
        finger_thickness=0.030,
        finger_z=(0.0584 - TCP_OFFSET, 0.0584 + 0.06 - TCP_OFFSET),
        pad_x=0.00875,
        pad_z=(0.0584 + 0.04525 - 0.00925 - TCP_OFFSET, 0.0584 + 0.04525 + 0.00925 - TCP_OFFSET),
        # panda_hand_collision0..2: a cylinder r 5 cm, 15 cm long along y, and spheres r 5 cm at its ends,
        # about the axis 3 cm along the hand's z (its face towards the fingers 2.3 cm behind the TCP).
        palm_capsule=(0.075, 0.05, 0.03 - TCP_OFFSET),
    )

    @property
    def X_EBase(self) -> np.ndarray:
        X = np.eye(4)
        X[2, 3] = -self.TCP_OFFSET
        return X

    def urdf_text(self) -> str:
        return _panda_urdf()


@functools.lru_cache(maxsize=1)
def _panda_urdf() -> str:
    from h2a_drake.robots.panda import HAND_URDF, prepare_panda

    return (prepare_panda(progress=False) / HAND_URDF).read_text()


# ----------------------------------------------------------------------------------------------------
# A wide parallel gripper made of primitives


class WideGripper(Hand):
    """A wide two-finger parallel gripper from primitive boxes (opening 0–14 cm, like a Robotiq 2F-140).

    Base link ``wide_base`` (a 7 × 18 × 6 cm palm box whose top face is 7.5 cm behind the TCP); each finger a
    2.4 × 1.2 × 8.7 cm box whose inner face is the pad (μ = 1), tip 1.2 cm beyond the TCP.
    """

    name = "wide"
    max_width = 0.14
    # No back-off: the palm sits 7.5 cm behind the TCP, and TIAGo's hang, where Γ moved 3-7 of 64 grasps, gave
    # 11/18 with a 2 cm back-off against 14/18 without (seeds 106-111, session 17).
    finger_stroke = 0.07
    pad_mu = 1.0
    grip_force = 40.0
    finger_kp = 1500.0
    finger_kd = 40.0
    finger_joint_names = ("wide_finger_left_joint", "wide_finger_right_joint")
    base_link_name = "wide_base"
    TCP_OFFSET = 0.135  # E along the base link's z
    PALM = (0.07, 0.18, 0.06)
    FINGER = (0.024, 0.012, 0.087)
    FINGER_TIP = 0.012  # beyond E along z
    geometry = FingerGeometry(
        palm_lo=(-0.035, -0.09, -TCP_OFFSET),
        palm_hi=(0.035, 0.09, -TCP_OFFSET + 0.06),
        finger_x=0.012,
        finger_thickness=0.012,
        finger_z=(FINGER_TIP - 0.087, FINGER_TIP),
        pad_x=0.011,
        pad_z=(-0.02, 0.008),
    )

    @property
    def X_EBase(self) -> np.ndarray:
        X = np.eye(4)
        X[2, 3] = -self.TCP_OFFSET
        return X

    def urdf_text(self) -> str:
        return _wide_urdf()


@functools.lru_cache(maxsize=1)
def _wide_urdf() -> str:
    g = WideGripper
    px, py, pz = g.PALM
    fx, fy, fz = g.FINGER
    zc = g.FINGER_TIP - 0.5 * fz  # finger box centre along z, in the finger frame (origin at E height)
    mu = f'<drake:proximity_properties><drake:mu_dynamic value="{g.pad_mu}"/>' \
         f'<drake:mu_static value="{g.pad_mu}"/></drake:proximity_properties>'

    def finger(side: str, sign: int) -> str:
        return f"""
  <link name="wide_finger_{side}">
    <inertial><mass value="0.08"/><inertia ixx="5e-5" ixy="0" ixz="0" iyy="5e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 {sign * 0.5 * fy} {zc}"/><geometry><box size="{fx} {fy} {fz}"/></geometry>
      <material name="wide_finger"><color rgba="0.2 0.2 0.2 1"/></material></visual>
    <collision name="wide_finger_{side}_pad"><origin xyz="0 {sign * 0.5 * fy} {zc}"/>
      <geometry><box size="{fx} {fy} {fz}"/></geometry>{mu}</collision>
  </link>
  <joint name="wide_finger_{side}_joint" type="prismatic">
    <origin xyz="0 0 {g.TCP_OFFSET}"/><parent link="wide_base"/><child link="wide_finger_{side}"/>
    <axis xyz="0 {sign} 0"/><limit lower="0" upper="{g.finger_stroke}" effort="150" velocity="0.5"/>
  </joint>
  <transmission name="wide_finger_{side}_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wide_finger_{side}_joint"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
    <actuator name="wide_finger_{side}_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>"""

    return f"""<?xml version="1.0"?>
<robot xmlns:drake="http://drake.mit.edu" name="wide">
  <link name="wide_base">
    <inertial><origin xyz="0 0 {0.5 * pz}"/><mass value="0.9"/>
      <inertia ixx="2.7e-3" ixy="0" ixz="0" iyy="6e-4" iyz="0" izz="2.8e-3"/></inertial>
    <visual><origin xyz="0 0 {0.5 * pz}"/><geometry><box size="{px} {py} {pz}"/></geometry>
      <material name="wide_palm"><color rgba="0.6 0.6 0.65 1"/></material></visual>
    <collision name="wide_palm"><origin xyz="0 0 {0.5 * pz}"/><geometry><box size="{px} {py} {pz}"/></geometry></collision>
  </link>{finger("left", 1)}{finger("right", -1)}
</robot>
"""


_HANDS: dict[str, type[Hand]] = {"panda": PandaHand, "wide": WideGripper}


def hand_names() -> list[str]:
    return list(_HANDS)


def get_hand(name: str) -> Hand:
    """The hand registered as ``name`` (H2AError if unknown)."""
    try:
        return _HANDS[name]()
    except (KeyError, TypeError):
        raise H2AError(f"unknown hand {name!r}; known hands: {', '.join(_HANDS)}") from None


__all__ = ["FingerGeometry", "Hand", "HandModel", "PandaHand", "WideGripper", "get_hand", "hand_names",
           "FLOATING_JOINT_SUFFIXES"]
