"""Franka Panda arm and hand for Drake, prepared from the PyPI package ``example-robot-data``.

:func:`prepare_panda` reads ``robots/panda_description`` of that package and writes, under
``models/generated/panda/`` (git-ignored)::

    panda_arm.urdf     panda_link0..panda_link8, panda_joint1..7 (source limits, inertias, effort and
                       velocity limits), one SimpleTransmission (-> Drake actuator) per joint
    panda_hand.urdf    panda_hand, panda_hand_tcp, panda_leftfinger/rightfinger on two INDEPENDENT
                       actuated prismatic joints panda_finger_joint1/2 (0..0.04 m each, no mimic)
    meshes/*.obj|mtl   visual meshes converted from .dae (normals, unique material names)
    panda.srdf         copy of the source's disable-collision pairs (Drake ignores SRDF)
    panda_meta.json    the source's hand mount and TCP transforms
    stamp.json         hash of the source files and of the converter version

Collision geometry is the sphere/cylinder set of ``panda_collision.urdf`` (fast queries), plus one box
pad per finger (the rubber fingertip box of ``panda.urdf``) with friction mu = 1.0 on every finger
geometry, so that a cup can be held by contact. The pads are compliant hydroelastic (:data:`PAD_MODULUS`):
against the mug's compliant body they hold by a patch, not by one point per tile.

:func:`add_panda` loads both into a MultibodyPlant; :func:`apply_srdf_collision_filters` turns the SRDF
pairs into SceneGraph collision filters (without them the primitive model is in self-collision at home).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata as importlib_metadata
import json
import os
import shutil
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import Frame, ModelInstanceIndex

from h2a_drake.errors import H2AError
from h2a_drake.io import replace_dir
from h2a_drake.paths import GENERATED_DIR, MODELS_DIR, PACKAGE_NAME, package_url
from h2a_drake.robots.meshes import MESH_CONVERTER_VERSION, dae_to_obj

SOURCE_DISTRIBUTION = "example-robot-data"
_SOURCE_MARKER = "robots/panda_description/urdf/panda.urdf"
_INSTALL_HINT = f"install the PyPI package {SOURCE_DISTRIBUTION} (pip install {SOURCE_DISTRIBUTION})"

#: Bump when the generated URDFs change; the stamp hashes it together with the mesh converter version.
PANDA_CONVERTER_VERSION = f"panda-3/mesh-{MESH_CONVERTER_VERSION}"
#: Finger pad tiles (across the finger, along the approach).
PAD_GRID = (2, 2)

PANDA_DIR = GENERATED_DIR / "panda"
ARM_URDF = "panda_arm.urdf"
HAND_URDF = "panda_hand.urdf"
SRDF = "panda.srdf"
META = "panda_meta.json"
STAMP = "stamp.json"

ARM_LINK_NAMES = tuple(f"panda_link{i}" for i in range(9))
ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
HAND_LINK_NAMES = ("panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger")
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
TCP_FRAME_NAME = "panda_hand_tcp"

#: Ready pose (the SRDF's "default" group state), rad, shape (7,).
Q_HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: Finger stroke per finger, m.
FINGER_MAX_M = 0.04
#: Effort limit per finger, N (the source's 100 N; a 70 N total grasp needs 35 N per finger).
FINGER_EFFORT_N = 100.0
#: Coulomb friction of every finger collision geometry (pads included).
FINGER_MU = 1.0
#: The pads' hydroelastic modulus (Pa): compliant, like the rubber they model.
PAD_MODULUS = 5.0e6

_DRAKE_NS = "http://drake.mit.edu"
# Serialising an ElementTree must keep the prefix: with ns0:, Drake would silently ignore its extensions.
ET.register_namespace("drake", _DRAKE_NS)


# ----------------------------------------------------------------------------------------------------
# Source location
# ----------------------------------------------------------------------------------------------------


def panda_source_dir() -> Path:
    """The installed ``robots/panda_description`` folder of ``example-robot-data``.

    Found through the distribution's file list (a cmeel package installs under ``cmeel.prefix/share``),
    not through a hard-coded path.

    Raises:
        H2AError: the package is not installed, or lacks a file the preparation needs.
    """
    try:
        dist = importlib_metadata.distribution(SOURCE_DISTRIBUTION)
    except importlib_metadata.PackageNotFoundError:
        raise H2AError(f"Franka Panda model source not found: {_INSTALL_HINT}") from None
    root = None
    for f in dist.files or ():
        if str(f).replace("\\", "/").endswith(_SOURCE_MARKER):
            root = Path(dist.locate_file(f)).resolve().parents[1]
            break
    if root is None:
        raise H2AError(f"{SOURCE_DISTRIBUTION} is installed but has no {_SOURCE_MARKER}: re{_INSTALL_HINT}")
    required = ["urdf/panda.urdf", "urdf/panda_collision.urdf", "srdf/panda.srdf"]
    missing = [r for r in required if not (root / r).is_file()]
    if missing or not any((root / "meshes" / "visual").glob("*.dae")):
        raise H2AError(
            f"incomplete Franka Panda source at {root} (missing {', '.join(missing) or 'visual .dae meshes'}): "
            f"re{_INSTALL_HINT}"
        )
    return root


def _source_files(src: Path) -> list[Path]:
    """The source files that determine the output, in a stable order."""
    files = [src / "urdf/panda.urdf", src / "urdf/panda_collision.urdf", src / "srdf/panda.srdf"]
    files += sorted((src / "meshes" / "visual").glob("*.dae"))
    return files


def _source_hash(src: Path) -> str:
    h = hashlib.sha256()
    for f in _source_files(src):
        h.update(f.relative_to(src).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------------
# URDF generation
# ----------------------------------------------------------------------------------------------------


def _parse_xml(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise H2AError(f"cannot parse {path}: {exc}") from exc


def _by_name(root: ET.Element, tag: str) -> dict[str, ET.Element]:
    return {e.get("name"): e for e in root.findall(tag)}


def _floats(text: str | None, n: int = 3) -> np.ndarray:
    if not text:
        return np.zeros(n)
    return np.array([float(x) for x in text.split()])


def _origin_transform(elem: ET.Element | None) -> RigidTransform:
    """X_PC of a URDF element's ``<origin>`` (identity when absent)."""
    origin = None if elem is None else elem.find("origin")
    if origin is None:
        return RigidTransform()
    return RigidTransform(RollPitchYaw(_floats(origin.get("rpy"))), _floats(origin.get("xyz")))


def _sub(parent: ET.Element, tag: str, **attrib: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrib.items()})


def _copy_origin(dst: ET.Element, src: ET.Element) -> None:
    origin = src.find("origin")
    if origin is not None:
        _sub(dst, "origin", xyz=origin.get("xyz", "0 0 0"), rpy=origin.get("rpy", "0 0 0"))


def _mesh_rel(dae_uri: str) -> str:
    return f"meshes/{Path(dae_uri).stem}.obj"


def _friction(collision: ET.Element, mu: float) -> None:
    props = _sub(collision, f"{{{_DRAKE_NS}}}proximity_properties")
    _sub(props, f"{{{_DRAKE_NS}}}mu_dynamic", value=f"{mu:g}")
    _sub(props, f"{{{_DRAKE_NS}}}mu_static", value=f"{mu:g}")


def _build_link(
    name: str,
    visual_src: ET.Element,
    collision_src: ET.Element | None,
    url_prefix: str,
    *,
    pad: ET.Element | None = None,
    mu: float | None = None,
) -> ET.Element:
    """A link with the visual/inertial of panda.urdf and the collisions of panda_collision.urdf."""
    link = ET.Element("link", {"name": name})
    inertial = visual_src.find("inertial")
    if inertial is not None:
        new = _sub(link, "inertial")
        _copy_origin(new, inertial)
        _sub(new, "mass", value=inertial.find("mass").get("value"))
        _sub(new, "inertia", **{k: v for k, v in inertial.find("inertia").attrib.items()})
    for i, vis in enumerate(visual_src.findall("visual")):
        mesh = vis.find("geometry/mesh")
        if mesh is None:
            continue
        new = _sub(link, "visual", name=f"{name}_visual{i}")
        _copy_origin(new, vis)
        geom = _sub(new, "geometry")
        _sub(geom, "mesh", filename=f"{url_prefix}/{_mesh_rel(mesh.get('filename'))}")
    for i, col in enumerate([] if collision_src is None else collision_src.findall("collision")):
        new = _sub(link, "collision", name=f"{name}_collision{i}")
        _copy_origin(new, col)
        geom = _sub(new, "geometry")
        shape = list(col.find("geometry"))[0]
        if shape.tag not in ("sphere", "cylinder", "box", "capsule"):
            raise H2AError(f"unexpected collision shape <{shape.tag}> on {name} in panda_collision.urdf")
        _sub(geom, shape.tag, **dict(shape.attrib))
        if mu is not None:
            _friction(new, mu)
    if pad is not None:
        # The pad as a 2 x 2 grid of tiles (across the finger, along the approach): with point contact one box
        # gives one contact point per pad, so nothing resists a held object turning about the closing axis.
        # The grasps in D_ro were verified with the same tiling (h2a_drake.grasping.hands).
        sx, sy, sz = _floats(pad.find("geometry/box").get("size"))
        origin = pad.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else "0 0 0")
        for i in range(PAD_GRID[0]):
            for k in range(PAD_GRID[1]):
                c = xyz + [(i + 0.5) / PAD_GRID[0] * sx - 0.5 * sx, 0.0, (k + 0.5) / PAD_GRID[1] * sz - 0.5 * sz]
                new = _sub(link, "collision", name=f"{name}_{i}{k}_pad")
                _sub(new, "origin", xyz=" ".join(f"{v:.6g}" for v in c), rpy="0 0 0")
                geom = _sub(new, "geometry")
                _sub(geom, "box", size=f"{0.96 * sx / PAD_GRID[0]:.6g} {sy:.6g} {0.96 * sz / PAD_GRID[1]:.6g}")
                _friction(new, FINGER_MU if mu is None else mu)
    return link


def _build_joint(src: ET.Element, *, effort: float | None = None) -> ET.Element:
    """A joint copied from panda.urdf without mimic/safety_controller; dynamics reduced to damping."""
    joint = ET.Element("joint", {"name": src.get("name"), "type": src.get("type")})
    _copy_origin(joint, src)
    _sub(joint, "parent", link=src.find("parent").get("link"))
    _sub(joint, "child", link=src.find("child").get("link"))
    axis = src.find("axis")
    if axis is not None:
        _sub(joint, "axis", xyz=axis.get("xyz"))
    limit = src.find("limit")
    if limit is not None:
        attrib = dict(limit.attrib)
        if effort is not None:
            attrib["effort"] = f"{effort:g}"
        _sub(joint, "limit", **attrib)
    dyn = src.find("dynamics")
    if dyn is not None and dyn.get("damping") is not None:
        _sub(joint, "dynamics", damping=dyn.get("damping"))
    return joint


def _transmission(robot: ET.Element, joint_name: str) -> None:
    tr = _sub(robot, "transmission", name=f"{joint_name}_transmission")
    ET.SubElement(tr, "type").text = "transmission_interface/SimpleTransmission"
    j = _sub(tr, "joint", name=joint_name)
    ET.SubElement(j, "hardwareInterface").text = "hardware_interface/EffortJointInterface"
    a = _sub(tr, "actuator", name=f"{joint_name}_motor")
    ET.SubElement(a, "mechanicalReduction").text = "1"


def _write_urdf(robot: ET.Element, path: Path) -> None:
    ET.register_namespace("drake", _DRAKE_NS)
    ET.indent(robot, space="  ")
    path.write_text('<?xml version="1.0"?>\n<!-- generated by h2a_drake.robots.panda from example-robot-data; '
                    "do not edit -->\n" + ET.tostring(robot, encoding="unicode") + "\n")


def _generate_urdfs(src: Path, out: Path, url_prefix: str) -> dict:
    """Writes panda_arm.urdf and panda_hand.urdf into ``out``; returns the metadata dict."""
    full = _parse_xml(src / "urdf/panda.urdf")
    prim = _parse_xml(src / "urdf/panda_collision.urdf")
    links_full = _by_name(full, "link")
    joints_full = _by_name(full, "joint")
    links_prim = _by_name(prim, "link")
    needed = set(ARM_LINK_NAMES) | set(HAND_LINK_NAMES)
    missing = sorted(needed - set(links_full))
    missing_j = sorted((set(ARM_JOINT_NAMES) | set(FINGER_JOINT_NAMES) | {"panda_hand_joint", "panda_hand_tcp_joint"})
                       - set(joints_full))
    if missing or missing_j:
        raise H2AError(f"panda.urdf of {SOURCE_DISTRIBUTION} lacks {', '.join(missing + missing_j)}")

    # Arm.
    arm = ET.Element("robot", {"name": "panda"})
    for name in ARM_LINK_NAMES:
        arm.append(_build_link(name, links_full[name], links_prim.get(name), url_prefix))
    for name in ARM_JOINT_NAMES + ("panda_joint8",):
        arm.append(_build_joint(joints_full[name]))
    for name in ARM_JOINT_NAMES:
        _transmission(arm, name)
    _write_urdf(arm, out / ARM_URDF)

    # Hand: the rubber fingertip box of panda.urdf is the pad (the last box of each finger).
    hand = ET.Element("robot", {"name": "panda_hand"})
    for name in HAND_LINK_NAMES:
        if name in ("panda_leftfinger", "panda_rightfinger"):
            boxes = [c for c in links_full[name].findall("collision") if c.find("geometry/box") is not None]
            if not boxes:
                raise H2AError(f"panda.urdf of {SOURCE_DISTRIBUTION}: {name} has no box fingertip")
            pad = max(boxes, key=lambda c: _floats(c.find("origin").get("xyz"))[2])  # highest z = tip
            hand.append(_build_link(name, links_full[name], links_prim.get(name), url_prefix, pad=pad, mu=FINGER_MU))
        else:
            hand.append(_build_link(name, links_full[name], links_prim.get(name), url_prefix))
    hand.append(_build_joint(joints_full["panda_hand_tcp_joint"]))
    for name in FINGER_JOINT_NAMES:
        hand.append(_build_joint(joints_full[name], effort=FINGER_EFFORT_N))
        _transmission(hand, name)
    # Compliant pads: against a compliant object part (the mug's body and handle) a patch, whose friction resists
    # the object turning about the closing axis; against the rest, point contact (hydroelastic_with_fallback).
    from h2a_drake.grasping.hands import _make_pads_compliant

    _make_pads_compliant(hand, PAD_MODULUS)
    _write_urdf(hand, out / HAND_URDF)

    X_8H = _origin_transform(joints_full["panda_hand_joint"])
    X_HT = _origin_transform(joints_full["panda_hand_tcp_joint"])
    if joints_full["panda_hand_joint"].find("parent").get("link") != "panda_link8":
        raise H2AError("panda.urdf: panda_hand_joint is not mounted on panda_link8")
    return {
        "X_8H": {"rpy": RollPitchYaw(X_8H.rotation()).vector().tolist(), "xyz": X_8H.translation().tolist()},
        "X_HT": {"rpy": RollPitchYaw(X_HT.rotation()).vector().tolist(), "xyz": X_HT.translation().tolist()},
    }


# ----------------------------------------------------------------------------------------------------
# Preparation
# ----------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _locked(lock_path: Path) -> Iterator[None]:
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _expected_files(out: Path, src: Path) -> list[Path]:
    meshes = [out / _mesh_rel(p.name) for p in (src / "meshes" / "visual").glob("*.dae")]
    return [out / ARM_URDF, out / HAND_URDF, out / SRDF, out / META] + meshes


def _is_up_to_date(out: Path, src: Path, source_hash: str) -> bool:
    try:
        stamp = json.loads((out / STAMP).read_text())
    except (OSError, ValueError):
        return False
    return (
        stamp.get("source_hash") == source_hash
        and stamp.get("converter_version") == PANDA_CONVERTER_VERSION
        and all(p.is_file() for p in _expected_files(out, src))
    )


def prepare_panda(force: bool = False, progress: bool = True, *, out_dir: str | Path | None = None) -> Path:
    """Converts the example-robot-data Panda into Drake-loadable files; returns their folder.

    Idempotent: skips all work when ``stamp.json`` matches the hash of the source files and
    :data:`PANDA_CONVERTER_VERSION` (and every output exists). Otherwise everything is written to a
    temporary sibling folder that is renamed into place only when complete, under a file lock, so no
    half-prepared folder is ever visible.

    Args:
        force: rebuild even when up to date.
        progress: print one-line progress messages to stderr.
        out_dir: target folder (default ``models/generated/panda``). The URDFs always reference meshes as
            ``package://h2a_models/generated/panda/...``, so only the default folder is loadable by
            :func:`add_panda`; another folder is for inspecting the conversion.

    Raises:
        H2AError: the source package is missing or malformed.
    """
    out = Path(out_dir) if out_dir is not None else PANDA_DIR
    src = panda_source_dir()
    source_hash = _source_hash(src)
    if not force and _is_up_to_date(out, src, source_hash):
        return out
    with _locked(out.parent / f".{out.name}.lock"):
        if not force and _is_up_to_date(out, src, source_hash):  # another process just finished it
            return out
        t0 = time.perf_counter()
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            daes = sorted((src / "meshes" / "visual").glob("*.dae"))
            if progress:
                print(f"panda: preparing Drake models from {src} -> {out}", file=sys.stderr)
            n_tri = 0
            for dae in daes:
                stats = dae_to_obj(dae, tmp / _mesh_rel(dae.name), name_prefix=f"panda_{dae.stem}")
                n_tri += stats.num_triangles
            url_prefix = package_url(out.relative_to(MODELS_DIR).as_posix()) if out.is_relative_to(MODELS_DIR) \
                else package_url((PANDA_DIR.relative_to(MODELS_DIR)).as_posix())
            meta = _generate_urdfs(src, tmp, url_prefix)
            shutil.copyfile(src / "srdf/panda.srdf", tmp / SRDF)
            (tmp / META).write_text(json.dumps(meta, indent=2) + "\n")
            (tmp / STAMP).write_text(json.dumps({
                "source": SOURCE_DISTRIBUTION,
                "source_version": importlib_metadata.version(SOURCE_DISTRIBUTION),
                "source_hash": source_hash,
                "converter_version": PANDA_CONVERTER_VERSION,
            }, indent=2) + "\n")
            os.chmod(tmp, 0o755)
            replace_dir(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if progress:
            print(f"panda: {len(daes)} meshes ({n_tri} triangles) and 2 URDFs written in "
                  f"{time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return out


# ----------------------------------------------------------------------------------------------------
# Loading into a plant
# ----------------------------------------------------------------------------------------------------


@dataclass
class PandaHandles:
    """What :func:`add_panda` added.

    Attributes:
        arm: model instance ``{prefix}panda`` (7 positions, 7 actuators).
        hand: model instance ``{prefix}panda_hand`` (2 positions, 2 actuators), or None.
        base_frame: panda_link0's body frame (welded to the world at X_WBase).
        ee_frame: the TCP frame ``panda_hand_tcp`` (0.1034 m along the hand's z beyond panda_hand); without
            a hand, a frame of the same name and pose fixed on panda_link8.
        arm_joint_names: panda_joint1..7.
        finger_joint_names: panda_finger_joint1/2 (empty without a hand).
        q_home: ready pose, shape (7,).
    """

    arm: ModelInstanceIndex
    hand: ModelInstanceIndex | None
    base_frame: Frame
    ee_frame: Frame
    arm_joint_names: tuple[str, ...] = ARM_JOINT_NAMES
    finger_joint_names: tuple[str, ...] = FINGER_JOINT_NAMES
    q_home: np.ndarray = field(default_factory=lambda: Q_HOME.copy())


def _rigid(d: dict) -> RigidTransform:
    return RigidTransform(RollPitchYaw(np.asarray(d["rpy"], float)), np.asarray(d["xyz"], float))


def _add_model(parser, path: Path, model_name: str):
    root = _parse_xml(path)
    root.set("name", model_name)
    plant = parser.plant()
    if plant.HasModelInstanceNamed(model_name):
        raise H2AError(f"the plant already has a model instance named {model_name!r}: pass another prefix")
    (instance,) = parser.AddModelsFromString(ET.tostring(root, encoding="unicode"), "urdf")
    return instance


def add_panda(plant, X_WBase: RigidTransform = RigidTransform(), *, with_hand: bool = True,
              prefix: str = "") -> PandaHandles:
    """Adds the Panda arm (and hand) to an un-finalized MultibodyPlant.

    Prepares the models first when needed (:func:`prepare_panda`, a no-op when up to date). Welds
    panda_link0 to the world at ``X_WBase`` and panda_hand to panda_link8 with the source's
    panda_hand_joint transform (rpy 0 0 -pi/4). Call :func:`apply_srdf_collision_filters` afterwards.

    Args:
        plant: a MultibodyPlant, not yet finalized (registered with a SceneGraph for collisions).
        X_WBase: pose of panda_link0 in the world.
        with_hand: also add the hand.
        prefix: model instance names become ``{prefix}panda`` and ``{prefix}panda_hand``.

    Raises:
        H2AError: the plant is finalized, a model of that name exists, or the source is missing.
    """
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.tree import FixedOffsetFrame

    if plant.is_finalized():
        raise H2AError("add_panda needs a MultibodyPlant that is not finalized yet")
    if not isinstance(X_WBase, RigidTransform):
        raise H2AError(f"X_WBase must be a pydrake RigidTransform, got {type(X_WBase).__name__}")
    out = prepare_panda(progress=True)
    meta = json.loads((out / META).read_text())
    parser = Parser(plant)
    if not parser.package_map().Contains(PACKAGE_NAME):
        parser.package_map().Add(PACKAGE_NAME, str(MODELS_DIR))
    arm = _add_model(parser, out / ARM_URDF, f"{prefix}panda")
    base_frame = plant.GetFrameByName("panda_link0", arm)
    plant.WeldFrames(plant.world_frame(), base_frame, X_WBase)
    link8 = plant.GetFrameByName("panda_link8", arm)
    X_8H = _rigid(meta["X_8H"])
    if with_hand:
        hand = _add_model(parser, out / HAND_URDF, f"{prefix}panda_hand")
        plant.WeldFrames(link8, plant.GetFrameByName("panda_hand", hand), X_8H)
        ee_frame = plant.GetFrameByName(TCP_FRAME_NAME, hand)
        fingers = FINGER_JOINT_NAMES
    else:
        hand = None
        ee_frame = plant.AddFrame(FixedOffsetFrame(TCP_FRAME_NAME, link8, X_8H @ _rigid(meta["X_HT"]), arm))
        fingers = ()
    return PandaHandles(arm=arm, hand=hand, base_frame=base_frame, ee_frame=ee_frame,
                        arm_joint_names=ARM_JOINT_NAMES, finger_joint_names=fingers, q_home=Q_HOME.copy())


def srdf_disabled_pairs(srdf_path: str | Path | None = None) -> list[tuple[str, str]]:
    """The (link1, link2) ``disable_collisions`` pairs of panda.srdf (default: the prepared copy)."""
    path = Path(srdf_path) if srdf_path is not None else prepare_panda(progress=False) / SRDF
    root = _parse_xml(path)
    return [(e.get("link1"), e.get("link2")) for e in root.iter("disable_collisions")]


def apply_srdf_collision_filters(plant, scene_graph, handles: PandaHandles) -> int:
    """Excludes collisions between each SRDF ``disable_collisions`` link pair; returns the pair count.

    Works across the arm and hand model instances. Pairs naming a link that is not in the plant (the hand
    links when ``with_hand=False``) are skipped.

    Call it after :func:`add_panda` (all Panda geometry must be registered: the filter is declared on the
    geometries attached to each body's frame at call time), before or after ``plant.Finalize()``, but
    before creating any Context: it edits the SceneGraph's model, which a Context copies when created.

    Raises:
        H2AError: the plant is not registered with a SceneGraph.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    if not plant.geometry_source_is_registered():
        raise H2AError("apply_srdf_collision_filters: the plant is not registered with a SceneGraph")
    instances = [handles.arm] + ([handles.hand] if handles.hand is not None else [])

    def frame_id(link: str):
        for instance in instances:
            if plant.HasBodyNamed(link, instance):
                return plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(link, instance).index())
        return None

    manager = scene_graph.collision_filter_manager()
    count = 0
    for a, b in srdf_disabled_pairs():
        fa, fb = frame_id(a), frame_id(b)
        if fa is None or fb is None:
            continue
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(fa), GeometrySet(fb)))
        count += 1
    return count


__all__ = [
    "ARM_JOINT_NAMES",
    "FINGER_JOINT_NAMES",
    "PANDA_DIR",
    "PandaHandles",
    "Q_HOME",
    "add_panda",
    "apply_srdf_collision_filters",
    "panda_source_dir",
    "prepare_panda",
    "srdf_disabled_pairs",
]
