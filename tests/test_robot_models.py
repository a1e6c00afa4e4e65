"""Franka Panda models prepared from example-robot-data (h2a_drake.robots.panda / meshes)."""

from __future__ import annotations

import importlib.metadata
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from h2a_drake.errors import H2AError
from h2a_drake.robots import panda
from h2a_drake.robots.panda import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    PAD_MODULUS,
    add_panda,
    apply_srdf_collision_filters,
    panda_source_dir,
    prepare_panda,
)

FOLDED_Q = np.array([0.0, 0.0, 0.0, -3.07, 0.0, 0.0, 0.0])  # elbow folded: link7 into link1


def _read_obj(path: Path):
    v, vn, faces, used = [], [], [], []
    mtllib = None
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            v.append(line.split()[1:4])
        elif line.startswith("vn "):
            vn.append(line.split()[1:4])
        elif line.startswith("f "):
            faces.append([[int(x) if x else 0 for x in c.split("/")] for c in line.split()[1:]])
        elif line.startswith("usemtl "):
            used.append(line.split(None, 1)[1])
        elif line.startswith("mtllib "):
            mtllib = line.split(None, 1)[1]
    return np.array(v, float), np.array(vn, float), np.array(faces, int), used, mtllib


@pytest.fixture(scope="module")
def prepared_tmp(tmp_path_factory):
    out = tmp_path_factory.mktemp("models") / "panda"
    prepare_panda(progress=False, out_dir=out)
    return out


def _station(filters: bool, q_arm=None, fingers=0.04, **kwargs):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    handles = add_panda(plant, **kwargs)
    n_pairs = apply_srdf_collision_filters(plant, scene_graph, handles) if filters else 0
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, handles.arm, handles.q_home if q_arm is None else q_arm)
    if handles.hand is not None:
        plant.SetPositions(plant_context, handles.hand, [fingers, fingers])
    return plant, scene_graph, handles, plant_context, n_pairs


def _collisions(plant, plant_context):
    query = plant.get_geometry_query_input_port().Eval(plant_context)
    inspector = query.inspector()
    pairs = [(inspector.GetName(p.id_A), inspector.GetName(p.id_B)) for p in query.ComputePointPairPenetration()]
    return query.HasCollisions(), pairs


# ---------------------------------------------------------------------------------------------------- source


def test_source_dir_found_through_distribution():
    src = panda_source_dir()
    assert (src / "urdf" / "panda_collision.urdf").is_file()
    assert (src / "srdf" / "panda.srdf").is_file()
    assert src.name == "panda_description"


def test_missing_source_package_gives_one_clear_line(monkeypatch):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(panda.importlib_metadata, "distribution", not_installed)
    with pytest.raises(H2AError) as info:
        prepare_panda(force=True, progress=False)
    message = str(info.value)
    assert "\n" not in message
    assert "example-robot-data" in message and "pip install" in message


def test_distribution_without_panda_files_is_reported(monkeypatch):
    class EmptyDist:
        files = []

    monkeypatch.setattr(panda.importlib_metadata, "distribution", lambda name: EmptyDist())
    with pytest.raises(H2AError, match="example-robot-data.*panda_description"):
        panda_source_dir()


# ---------------------------------------------------------------------------------------------------- preparation


def test_objs_have_normals_consistent_with_winding(prepared_tmp):
    objs = sorted((prepared_tmp / "meshes").glob("*.obj"))
    assert {p.stem for p in objs} == {"finger", "hand"} | {f"link{i}" for i in range(8)}
    for obj in objs:
        v, vn, faces, used, mtllib = _read_obj(obj)
        assert len(vn) > 0 and len(faces) > 100, obj.name
        assert faces.shape[1:] == (3, 3) and np.all(faces[:, :, 2] >= 1), f"{obj.name}: faces without normals"
        assert np.allclose(np.linalg.norm(vn, axis=1), 1.0, atol=1e-3)
        tri = v[faces[:, :, 0] - 1]
        n_face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        agree = np.einsum("ij,ij->i", n_face, vn[faces[:, :, 2] - 1].sum(axis=1)) > 0
        assert agree.mean() > 0.99, f"{obj.name}: normals disagree with winding"
        assert mtllib == obj.with_suffix(".mtl").name
        assert np.abs(v).max() < 0.35, f"{obj.name}: not in metres"


def test_material_names_unique_across_meshes(prepared_tmp):
    owner: dict[str, str] = {}
    for mtl in sorted((prepared_tmp / "meshes").glob("*.mtl")):
        names = re.findall(r"^newmtl (\S+)$", mtl.read_text(), flags=re.M)
        assert names, mtl.name
        for name in names:
            assert name not in owner, f"material {name} in both {owner.get(name)} and {mtl.name}"
            owner[name] = mtl.name
        used = re.findall(r"^usemtl (\S+)$", mtl.with_suffix(".obj").read_text(), flags=re.M)
        assert used and set(used) <= set(names)
    # The link0 mesh keeps its several materials (dark and light parts), not one merged colour.
    link0 = [n for n, m in owner.items() if m == "link0.mtl"]
    assert len(link0) > 1


def test_prepare_is_idempotent_and_atomic(prepared_tmp):
    stamp = prepared_tmp / "stamp.json"
    before = stamp.stat().st_mtime_ns
    assert prepare_panda(progress=False, out_dir=prepared_tmp) == prepared_tmp
    assert stamp.stat().st_mtime_ns == before, "up-to-date preparation rewrote files"
    data = json.loads(stamp.read_text())
    assert data["converter_version"] == panda.PANDA_CONVERTER_VERSION and len(data["source_hash"]) == 64
    # A stale stamp (other converter version) triggers a rebuild; no temporary folder remains.
    stamp.write_text(json.dumps({**data, "converter_version": "old"}))
    prepare_panda(progress=False, out_dir=prepared_tmp)
    assert json.loads(stamp.read_text())["converter_version"] == panda.PANDA_CONVERTER_VERSION
    leftovers = [p.name for p in prepared_tmp.parent.iterdir() if p.name.startswith(".panda.") and p.is_dir()]
    assert leftovers == []


def test_generated_urdfs_keep_source_limits_and_use_package_urls(prepared_tmp):
    src = ET.parse(panda_source_dir() / "urdf" / "panda.urdf").getroot()
    arm = ET.parse(prepared_tmp / "panda_arm.urdf").getroot()
    hand = ET.parse(prepared_tmp / "panda_hand.urdf").getroot()
    src_limits = {j.get("name"): j.find("limit").attrib for j in src.iter("joint") if j.find("limit") is not None}
    for name in ARM_JOINT_NAMES:
        (joint,) = [j for j in arm.findall("joint") if j.get("name") == name]
        assert joint.find("limit").attrib == src_limits[name]
    assert [t.find("joint").get("name") for t in arm.iter("transmission")] == list(ARM_JOINT_NAMES)
    assert not list(hand.iter("mimic"))
    for mesh in list(arm.iter("mesh")) + list(hand.iter("mesh")):
        assert mesh.get("filename").startswith("package://h2a_models/generated/panda/meshes/")
        assert mesh.get("filename").endswith(".obj")


# ---------------------------------------------------------------------------------------------------- loading


def test_add_panda_loads_arm_and_independent_actuated_fingers():
    plant, _, handles, ctx, _ = _station(True)
    assert plant.num_positions(handles.arm) == 7 and plant.num_positions(handles.hand) == 2
    assert plant.num_actuated_dofs(handles.arm) == 7 and plant.num_actuated_dofs(handles.hand) == 2
    assert plant.GetModelInstanceName(handles.arm) == "panda"
    assert plant.GetModelInstanceName(handles.hand) == "panda_hand"
    j1 = plant.GetJointByName("panda_joint1", handles.arm)
    assert j1.position_lower_limits()[0] == pytest.approx(-2.8973)
    assert plant.GetJointActuatorByName("panda_joint1_motor", handles.arm).effort_limit() == pytest.approx(87.0)
    assert plant.GetJointActuatorByName("panda_joint7_motor", handles.arm).effort_limit() == pytest.approx(12.0)
    for name in FINGER_JOINT_NAMES:
        joint = plant.GetJointByName(name, handles.hand)
        assert joint.position_lower_limits()[0] == 0.0 and joint.position_upper_limits()[0] == pytest.approx(0.04)
        actuator = plant.GetJointActuatorByName(f"{name}_motor", handles.hand)
        assert actuator.effort_limit() >= 35.0  # 70 N total grasp
    # Independent: the two fingers hold different openings.
    plant.SetPositions(ctx, handles.hand, [0.01, 0.03])
    left = plant.GetFrameByName("panda_leftfinger", handles.hand)
    right = plant.GetFrameByName("panda_rightfinger", handles.hand)
    p_LR = plant.CalcRelativeTransform(ctx, left, right).translation()
    assert np.linalg.norm(p_LR) == pytest.approx(0.04, abs=1e-9)


def test_tcp_is_01034_beyond_link8_and_base_at_X_WBase():
    X_WBase = RigidTransform(RollPitchYaw(0, 0, 0.3), [0.2, -0.1, 0.75])
    plant, _, handles, ctx, _ = _station(True, X_WBase=X_WBase)
    link8 = plant.GetFrameByName("panda_link8", handles.arm)
    X_8T = plant.CalcRelativeTransform(ctx, link8, handles.ee_frame)
    assert np.allclose(X_8T.translation(), [0, 0, 0.1034], atol=1e-9)
    assert np.allclose(RollPitchYaw(X_8T.rotation()).vector(), [0, 0, -np.pi / 4], atol=1e-9)
    X_WB = plant.CalcRelativeTransform(ctx, plant.world_frame(), handles.base_frame)
    assert X_WB.IsNearlyEqualTo(X_WBase, 1e-12)
    assert handles.ee_frame.name() == "panda_hand_tcp"
    assert handles.q_home.shape == (7,)


def test_without_hand_tcp_frame_has_same_pose():
    plant, _, handles, ctx, _ = _station(True, with_hand=False)
    assert handles.hand is None and handles.finger_joint_names == ()
    link8 = plant.GetFrameByName("panda_link8", handles.arm)
    X_8T = plant.CalcRelativeTransform(ctx, link8, handles.ee_frame)
    assert np.allclose(X_8T.translation(), [0, 0, 0.1034], atol=1e-9)
    assert plant.num_positions() == 7


def test_two_pandas_with_prefixes_and_duplicate_name_error():
    plant = MultibodyPlant(0.0)
    left = add_panda(plant, RigidTransform([0, 0.5, 0]), prefix="left_")
    right = add_panda(plant, RigidTransform([0, -0.5, 0]), prefix="right_")
    assert plant.GetModelInstanceName(left.hand) == "left_panda_hand"
    assert plant.GetModelInstanceName(right.arm) == "right_panda"
    with pytest.raises(H2AError, match="left_panda"):
        add_panda(plant, prefix="left_")
    plant.Finalize()
    assert plant.num_positions() == 18


def test_finger_pads_have_friction():
    plant, scene_graph, handles, ctx, _ = _station(True)
    inspector = plant.get_geometry_query_input_port().Eval(ctx).inspector()
    body = plant.GetBodyByName("panda_leftfinger", handles.hand)
    names, compliant = {}, {}
    for gid in plant.GetCollisionGeometriesForBody(body):
        props = inspector.GetProximityProperties(gid)
        names[inspector.GetName(gid)] = props.GetProperty("material", "coulomb_friction")
        # (SceneGraph's defaults give every geometry an "undefined" compliance and a 1e7 Pa modulus.)
        modulus = props.GetPropertyOrDefault("hydroelastic", "hydroelastic_modulus", 0.0)
        compliant[inspector.GetName(gid)] = modulus == PAD_MODULUS
    pads = [v for k, v in names.items() if k.endswith("_pad")]
    assert len(pads) == 4  # the pad as a 2 x 2 grid of tiles (several contact points under point contact)
    for pad in pads:
        assert pad.static_friction() == pytest.approx(1.0) and pad.dynamic_friction() == pytest.approx(1.0)
    # The pads, and only they, are compliant hydroelastic: a patch on the mug's compliant body.
    assert {k: v for k, v in compliant.items() if v} == {k: True for k in names if k.endswith("_pad")}


# ---------------------------------------------------------------------------------------------------- collisions


def test_srdf_filters_remove_self_collision_at_home():
    plant, _, _, ctx, n_pairs = _station(True)
    assert n_pairs == len(panda.srdf_disabled_pairs()) > 30
    has, pairs = _collisions(plant, ctx)
    assert not has, pairs
    plant.SetPositions(ctx, plant.GetModelInstanceByName("panda_hand"), [0.0, 0.0])  # fingers closed
    assert not _collisions(plant, ctx)[0]


def test_without_filters_home_is_in_self_collision():
    plant, _, _, ctx, _ = _station(False)
    has, pairs = _collisions(plant, ctx)
    assert has and pairs


def test_filters_are_not_over_broad_folded_elbow_collides():
    plant, _, _, ctx, _ = _station(True, q_arm=FOLDED_Q)
    has, pairs = _collisions(plant, ctx)
    assert has
    assert any("panda_link1" in a + b and "panda_link7" in a + b for a, b in pairs), pairs


def test_filters_without_hand_skip_hand_pairs():
    plant, _, handles, ctx, n_pairs = _station(True, with_hand=False)
    assert 0 < n_pairs < len(panda.srdf_disabled_pairs())
    assert not _collisions(plant, ctx)[0]


# ---------------------------------------------------------------------------------------------------- rendering


def test_vtk_renders_the_visual_meshes():
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        MakeRenderEngineVtk,
        RenderCameraCore,
        RenderEngineVtkParams,
    )
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    handles = add_panda(plant)
    plant.Finalize()
    core = RenderCameraCore("vtk", CameraInfo(160, 120, np.pi / 3), ClippingRange(0.05, 5.0), RigidTransform())
    X_WC = RigidTransform(RollPitchYaw(-np.pi / 2 - 0.3, 0, np.pi / 2), [1.0, 0.0, 0.8])  # looks along -x
    camera = builder.AddSystem(RgbdSensor(scene_graph.world_frame_id(), X_WC, ColorRenderCamera(core, False),
                                          DepthRenderCamera(core, DepthRange(0.05, 5.0))))
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyContextFromRoot(context), handles.arm, handles.q_home)
    rgb = camera.color_image_output_port().Eval(camera.GetMyContextFromRoot(context)).data[:, :, :3].astype(int)
    robot = np.abs(rgb - rgb[0, 0]).sum(axis=-1) > 30
    assert robot.mean() > 0.01, "robot not visible"
    gray = rgb[robot].mean(axis=1)
    assert (gray < 90).any() and (gray > 180).any(), "expected dark and light materials"


# ---------------------------------------------------------------------------------------------------- contact


def test_hand_holds_cup_by_contact():
    """A 0.3 kg cup (R 3.5 cm, H 9 cm, mu 0.5) squeezed by ~33 N per finger does not slip (SAP, 2 ms)."""
    from pydrake.geometry import AddContactMaterial, Cylinder, ProximityProperties
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import PdControllerGains, SpatialInertia
    from pydrake.systems.analysis import Simulator

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap"), builder)
    handles = add_panda(plant)
    apply_srdf_collision_filters(plant, scene_graph, handles)
    radius, height = 0.035, 0.09
    cup = plant.AddRigidBody("cup", plant.AddModelInstance("cup"),
                             SpatialInertia.SolidCylinderWithMass(0.3, radius, height, [0, 0, 1]))
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    plant.RegisterCollisionGeometry(cup, RigidTransform(), Cylinder(radius, height), "cup", props)
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        finger = "finger" in actuator.name()
        actuator.set_controller_gains(PdControllerGains(p=1000.0 if finger else 2000.0, d=5.0 if finger else 100.0))
    plant.Finalize()
    simulator = Simulator(builder.Build())
    ctx = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPositions(ctx, handles.arm, handles.q_home)
    plant.SetPositions(ctx, handles.hand, [radius, radius])
    X_WT = plant.CalcRelativeTransform(ctx, plant.world_frame(), handles.ee_frame)
    # Cup top 5 mm below the palm's collision cylinder; pads on its upper part.
    plant.SetFreeBodyPose(ctx, cup, RigidTransform(X_WT.translation() - [0, 0, 0.0266]))
    plant.get_desired_state_input_port(handles.arm).FixValue(ctx, np.r_[handles.q_home, np.zeros(7)])
    plant.get_desired_state_input_port(handles.hand).FixValue(ctx, np.zeros(4))  # close: squeeze
    plant.get_actuation_input_port().FixValue(ctx, np.zeros(plant.num_actuated_dofs()))

    def cup_in_tcp():
        X_TW = plant.CalcRelativeTransform(ctx, handles.ee_frame, plant.world_frame())
        return X_TW @ plant.EvalBodyPoseInWorld(ctx, cup).translation()

    simulator.AdvanceTo(0.3)
    p0 = cup_in_tcp()
    simulator.AdvanceTo(1.5)
    slip = np.linalg.norm(cup_in_tcp() - p0)
    assert slip < 1e-3, f"cup slipped {slip * 1e3:.2f} mm in the grasp"
    assert 0.025 < plant.GetPositions(ctx, handles.hand)[0] < radius  # fingers stopped by the cup


def test_finger_pad_friction_reaches_drake():
    """The drake: extensions survive re-serialisation in add_panda (an ns0: prefix would be ignored)."""
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    from h2a_drake.robots.panda import add_panda

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.002), builder)
    handles = add_panda(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    pad = plant.GetBodyByName("panda_leftfinger", handles.hand)
    props = [inspector.GetProximityProperties(g) for g in plant.GetCollisionGeometriesForBody(pad)]
    assert props and all(p.HasProperty("material", "coulomb_friction") for p in props)
