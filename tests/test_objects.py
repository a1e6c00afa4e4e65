"""Tests of the generated task objects (h2a_drake.assets.objects)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import trimesh

from h2a_drake.assets import objects
from h2a_drake.assets.objects import (
    object_info,
    object_names,
    object_sdf_path,
    object_sdf_url,
    prepare_objects,
    sample_points,
)
from h2a_drake.errors import H2AError
from h2a_drake.paths import make_package_map

from pydrake.geometry import (
    AddContactMaterial,
    Box,
    ClippingRange,
    ColorRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    ProximityProperties,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo

REQUIRED = [
    "cup", "cup_tall", "cup_handle", "bowl", "bowl_wide", "bowl_deep", "mug", "mug_tree_2", "mug_tree_3",
    "mug_tree_4", "plate", "cookie_box", "kettle", "utensil",
]
TABLE_TOP = 0.0


@pytest.fixture(scope="module")
def objects_root():
    return prepare_objects()


def _plant_config():
    return MultibodyPlantConfig(
        time_step=0.002, discrete_contact_approximation="sap", contact_model="hydroelastic_with_fallback"
    )


def _parser(plant):
    parser = Parser(plant)
    parser.package_map().AddMap(make_package_map())
    return parser


def _add_table(plant):
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    X_WT = RigidTransform([0.0, 0.0, TABLE_TOP - 0.025])
    plant.RegisterCollisionGeometry(plant.world_body(), X_WT, Box(1.0, 1.0, 0.05), "table", props)


# ---------------------------------------------------------------------------------------------------


def test_catalogue_names_and_unknown_name():
    assert set(REQUIRED) <= set(object_names())
    with pytest.raises(H2AError, match="unknown object 'teapot'.*cup_handle"):
        object_info("teapot")
    with pytest.raises(H2AError):
        object_sdf_url("teapot", prepare=False)


def test_every_sdf_parses_with_valid_mass_and_collision(objects_root):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(_plant_config(), builder)
    instances = {}
    for name in object_names():
        (instance,) = _parser(plant).AddModels(url=object_sdf_url(name))
        instances[name] = instance
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    for name, instance in instances.items():
        info = object_info(name)
        assert plant.GetModelInstanceName(instance) == name
        body = plant.GetBodyByName("body", instance)
        M = body.default_spatial_inertia()
        assert M.get_mass() > 0 and M.IsPhysicallyValid(), name
        assert M.get_mass() == pytest.approx(info.mass, rel=1e-6)
        np.testing.assert_allclose(M.get_com(), info.com, atol=1e-7)
        # Centre of mass inside the bounding box.
        assert np.all(np.asarray(info.com) > np.asarray(info.aabb_min))
        assert np.all(np.asarray(info.com) < np.asarray(info.aabb_max))
        frame_id = plant.GetBodyFrameIdOrThrow(body.index())
        collisions = inspector.GetGeometries(frame_id, Role.kProximity)
        visuals = inspector.GetGeometries(frame_id, Role.kIllustration)
        assert len(collisions) >= 1 and len(visuals) == 1, name
        for g in collisions:
            props = inspector.GetProximityProperties(g)
            assert props.GetProperty("material", "coulomb_friction").static_friction() == 0.5
    # Realistic masses.
    assert 0.05 < object_info("cup").mass < 0.3
    assert object_info("mug").mass == pytest.approx(0.30)
    assert 0.15 < object_info("bowl").mass < 0.6


def test_hydroelastic_only_on_the_mug_and_the_branches(objects_root):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(_plant_config(), builder)
    mug = _parser(plant).AddModels(url=object_sdf_url("mug"))[0]
    tree = _parser(plant).AddModels(url=object_sdf_url("mug_tree_3"))[0]
    cup = _parser(plant).AddModels(url=object_sdf_url("cup"))[0]
    plant.Finalize()
    inspector = scene_graph.model_inspector()

    def shapes_by_compliance(instance):
        frame_id = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName("body", instance).index())
        out = {True: [], False: []}
        for g in inspector.GetGeometries(frame_id, Role.kProximity):
            props = inspector.GetProximityProperties(g)
            compliant = props.HasProperty("hydroelastic", "compliance_type")
            if compliant:
                assert props.GetProperty("hydroelastic", "hydroelastic_modulus") == pytest.approx(5e6)
            out[compliant].append(inspector.GetShape(g).__class__.__name__)
        return out

    m = shapes_by_compliance(mug)
    assert m[True] == ["Cylinder"] + ["Capsule"] * 6  # the body (held by the compliant pads), the handle
    assert "Cylinder" not in m[False]
    t = shapes_by_compliance(tree)
    assert t[True] == ["Capsule"] * 3
    assert shapes_by_compliance(cup)[True] == []
    assert shapes_by_compliance(cup)[False].count("Box") == 16


def test_visual_obj_has_normals_and_own_colour(objects_root):
    colours = set()
    for name in object_names():
        folder = objects_root / name
        text = (folder / f"{name}.obj").read_text()
        lines = text.splitlines()
        nv = sum(ln.startswith("v ") for ln in lines)
        vn = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("vn ")])
        assert nv > 0 and len(vn) == nv, name
        np.testing.assert_allclose(np.linalg.norm(vn, axis=1), 1.0, atol=1e-4)
        assert f"mtllib {name}.mtl" in text and f"usemtl {name}_material" in text
        mtl = (folder / f"{name}.mtl").read_text()
        kd = next(ln for ln in mtl.splitlines() if ln.startswith("Kd "))
        colours.add(kd)
        # Outward normals: on a watertight mesh, the mean of (p - centroid)·n is positive.
        mesh = trimesh.load(folder / f"{name}.obj", force="mesh", process=False)
        assert np.mean(np.einsum("ij,ij->i", mesh.vertices - mesh.centroid, mesh.vertex_normals)) > 0
    assert len(colours) == len(object_names())


def test_info_agrees_with_mesh_and_collision(objects_root):
    for name in object_names():
        info = object_info(name)
        mesh = trimesh.load(objects_root / name / f"{name}.obj", force="mesh")
        np.testing.assert_allclose(mesh.bounds[0], info.aabb_min, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(mesh.bounds[1], info.aabb_max, atol=1e-5, err_msg=name)
        # Body frame: bottom at z = 0, centred in x-y (handles and spouts only stick out sideways).
        assert info.aabb_min[2] == pytest.approx(0.0, abs=1e-9)
        assert info.collision_aabb_min[2] == pytest.approx(0.0, abs=1e-9)
        # The collision primitives fill the same box as the visual (≤ 2 mm; polygon walls stick out).
        np.testing.assert_allclose(info.collision_aabb_min, info.aabb_min, atol=2e-3, err_msg=name)
        np.testing.assert_allclose(info.collision_aabb_max, info.aabb_max, atol=2e-3, err_msg=name)


def test_container_and_bowl_facts():
    for name in ["cup", "cup_tall", "cup_handle"]:
        info = object_info(name)
        assert info.kind == "container"
        assert 2 * info.outer_radius <= 0.07  # graspable by the Panda hand (8 cm opening)
        assert 0.002 <= info.wall_thickness <= 0.005
        assert info.inner_radius == pytest.approx(info.outer_radius - info.wall_thickness, abs=2e-4)
    assert object_info("cup").outer_radius == pytest.approx(0.033)
    assert object_info("cup").rim_height == pytest.approx(0.09)
    assert object_info("cup_tall").rim_height > object_info("cup").rim_height
    assert object_info("cup_tall").outer_radius < object_info("cup").outer_radius
    assert object_info("cup_handle").handle_clearance > 0.012
    assert object_info("cup").handle_center is None
    for name in ["bowl", "bowl_wide", "bowl_deep"]:
        info = object_info(name)
        assert info.kind == "bowl"
        assert info.inner_radius > info.inner_radius_bottom > 0.05
        # A bowl fits on the plate's flat part.
        assert info.outer_radius_bottom < object_info("plate").inner_radius
        # The cookie box stands inside on the floor.
        sx, sy, _ = object_info("cookie_box").size
        assert np.hypot(sx, sy) / 2 < info.inner_radius_bottom
    assert object_info("bowl").inner_radius == pytest.approx(0.08, abs=0.003)
    assert object_info("bowl").rim_height == pytest.approx(0.06)
    # Inner radius of the collision walls matches the info (straight cup: the boxes' inner faces).
    parts = [p for p in objects.collision_parts("cup") if p.shape == "box"]
    assert len(parts) == 16
    inner = [np.linalg.norm(p.X_BP[:2, 3]) - 0.5 * p.size[0] for p in parts]
    np.testing.assert_allclose(inner, object_info("cup").inner_radius, atol=1e-6)
    # Neighbouring wall boxes overlap (no slit a sphere could pass).
    side = 2 * object_info("cup").outer_radius * np.tan(np.pi / 16)
    assert all(p.size[1] > 1.04 * side for p in parts)


def test_mug_and_tree_facts():
    mug = object_info("mug")
    assert mug.outer_radius <= 0.035 and mug.rim_height == pytest.approx(0.095)
    assert np.linalg.norm(mug.handle_axis) == pytest.approx(1.0)
    assert mug.handle_clearance > 0.015  # a 9–10 mm branch threads with margin
    assert mug.handle_tube_radius == pytest.approx(0.005)
    assert mug.handle_center[0] + mug.handle_radius + mug.handle_tube_radius == pytest.approx(mug.aabb_max[0])
    for n in (2, 3, 4):
        tree = object_info(f"mug_tree_{n}")
        assert tree.kind == "mug_tree" and len(tree.branches) == n
        heights = [b.root[2] for b in tree.branches]
        yaws = [np.arctan2(b.direction[1], b.direction[0]) for b in tree.branches]
        assert len(set(np.round(heights, 4))) == n and len(set(np.round(yaws, 4))) == n
        for b in tree.branches:
            d = np.asarray(b.direction)
            assert np.linalg.norm(d) == pytest.approx(1.0)
            assert np.degrees(np.arcsin(d[2])) == pytest.approx(30.0)
            assert b.length == pytest.approx(0.12) and 2 * b.radius == pytest.approx(0.009)
            assert np.hypot(*b.root[:2]) == pytest.approx(tree.post_radius)
            assert b.tip[2] < tree.aabb_max[2] + 1e-9
            # A hanging mug (≈ 10 cm below the branch) clears the table.
            assert b.root[2] > 0.15
    plate = object_info("plate")
    assert plate.radius > plate.inner_radius and plate.rim_height > plate.height
    assert object_info("cookie_box").size[0] == pytest.approx(0.04)


def test_sample_points():
    a = sample_points("mug", 500, seed=3)
    b = sample_points("mug", 500, seed=3)
    c = sample_points("mug", 500, seed=4)
    assert a.shape == (500, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    info = object_info("mug")
    assert np.all(a >= np.asarray(info.aabb_min) - 1e-9) and np.all(a <= np.asarray(info.aabb_max) + 1e-9)
    # Points lie on the surface.
    _, dist, _ = trimesh.proximity.closest_point(objects.object_mesh("mug"), a[:50])
    assert dist.max() < 1e-6
    # Some points on the handle.
    assert np.sum(a[:, 0] > info.outer_radius + 0.005) > 10
    with pytest.raises(H2AError):
        sample_points("mug", 0)


def test_prepare_is_idempotent_and_atomic(tmp_path, monkeypatch):
    root = tmp_path / "objects"
    monkeypatch.setattr(objects, "OBJECTS_DIR", root)
    assert prepare_objects() == root
    stamp = json.loads((root / "stamp.json").read_text())
    assert sorted(stamp["objects"]) == sorted(object_names())
    sdf = root / "cup" / "cup.sdf"
    mtime = sdf.stat().st_mtime_ns
    prepare_objects()
    assert sdf.stat().st_mtime_ns == mtime  # unchanged: nothing rewritten
    # A stale stamp (other parameters) or a missing file regenerates everything.
    (root / "stamp.json").write_text(json.dumps({"hash": "stale", "objects": stamp["objects"]}))
    prepare_objects()
    assert json.loads((root / "stamp.json").read_text()) == stamp
    (root / "mug" / "mug.obj").unlink()
    prepare_objects()
    assert (root / "mug" / "mug.obj").is_file()
    prepare_objects(force=True)
    # No temporary folders left next to it.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["objects"]
    assert object_sdf_path("cup") == sdf


# ---------------------------------------------------------------------------------------------------
# Short simulations (discrete SAP, 2 ms, hydroelastic with point fallback)


@pytest.mark.parametrize("bowl", ["bowl", "bowl_wide", "bowl_deep"])
def test_bowl_rests_on_plate(objects_root, bowl):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(_plant_config(), builder)
    _add_table(plant)
    plate = _parser(plant).AddModels(url=object_sdf_url("plate"))[0]
    bowl_i = _parser(plant).AddModels(url=object_sdf_url(bowl))[0]
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    plate_top = object_info("plate").height
    plate_body = plant.GetBodyByName("body", plate)
    bowl_body = plant.GetBodyByName("body", bowl_i)
    plant.SetFreeBodyPose(pc, plate_body, RigidTransform([0.0, 0.0, TABLE_TOP + 0.001]))
    X_WB0 = RigidTransform(RollPitchYaw(0, 0, 0.3), [0.01, -0.005, TABLE_TOP + plate_top + 0.01])
    plant.SetFreeBodyPose(pc, bowl_body, X_WB0)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(1.5)
    print(f"{bowl} on plate: RTF {1.5 / (time.perf_counter() - t0):.2f}")
    X_WB = plant.EvalBodyPoseInWorld(pc, bowl_body)
    X_WP = plant.EvalBodyPoseInWorld(pc, plate_body)
    V = plant.EvalBodySpatialVelocityInWorld(pc, bowl_body)
    # On the plate: not slid, not sunk, not tilted, at rest.
    assert np.linalg.norm(X_WB.translation()[:2] - X_WB0.translation()[:2]) < 0.003
    assert X_WB.translation()[2] - (X_WP.translation()[2] + plate_top) == pytest.approx(0.0, abs=0.0005)
    assert X_WP.translation()[2] == pytest.approx(TABLE_TOP, abs=0.0005)
    assert X_WB.rotation().matrix()[2, 2] > np.cos(np.radians(1.0))
    assert np.linalg.norm(V.translational()) < 0.005


def test_spheres_stay_in_cup(objects_root):
    info = object_info("cup")
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(_plant_config(), builder)
    _add_table(plant)
    cup = plant.GetBodyByName("body", _parser(plant).AddModels(url=object_sdf_url("cup"))[0])
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    r, m = 0.007, 0.003
    balls = []
    spheres = plant.AddModelInstance("spheres")
    for i in range(15):
        b = plant.AddRigidBody(f"ball{i}", spheres, SpatialInertia(m, np.zeros(3), UnitInertia.SolidSphere(r)))
        plant.RegisterCollisionGeometry(b, RigidTransform(), Sphere(r), f"ball{i}", props)
        balls.append(b)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    plant.SetFreeBodyPose(pc, cup, RigidTransform([0.0, 0.0, TABLE_TOP]))
    # 5 layers of 3, from inside the cup to above its rim.
    for i, b in enumerate(balls):
        layer, k = divmod(i, 3)
        a = 2 * np.pi * k / 3 + 0.5 * layer
        p = [0.013 * np.cos(a), 0.013 * np.sin(a), TABLE_TOP + 0.02 + 0.02 * layer]
        plant.SetFreeBodyPose(pc, b, RigidTransform(p))
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(1.0)
    print(f"spheres in cup: RTF {1.0 / (time.perf_counter() - t0):.2f}")
    X_WC = plant.EvalBodyPoseInWorld(pc, cup)
    assert X_WC.rotation().matrix()[2, 2] > np.cos(np.radians(2.0))
    p_CB = np.array([(X_WC.inverse() @ plant.EvalBodyPoseInWorld(pc, b)).translation() for b in balls])
    radial = np.linalg.norm(p_CB[:, :2], axis=1)
    assert np.all(radial < info.inner_radius - r + 1e-3)
    assert np.all(p_CB[:, 2] > info.bottom_thickness + r - 1e-3)
    assert np.all(p_CB[:, 2] < info.rim_height)


@pytest.mark.parametrize("branch_index", [0, 1])
def test_mug_hangs_on_branch(objects_root, branch_index):
    """Released upright with a branch through its handle, the mug comes to rest hanging by the handle."""
    mug_info = object_info("mug")
    tree_info = object_info("mug_tree_2")
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(_plant_config(), builder)
    _add_table(plant)
    tree = _parser(plant).AddModels(url=object_sdf_url("mug_tree_2"))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("body", tree), RigidTransform([0, 0, TABLE_TOP]))
    mug = plant.GetBodyByName("body", _parser(plant).AddModels(url=object_sdf_url("mug"))[0])
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    branch = tree_info.branches[branch_index]
    d = np.asarray(branch.direction)
    h = np.array([d[0], d[1], 0.0]) / np.hypot(d[0], d[1])
    # Mug +y (handle axis) along the branch's horizontal direction, so the branch threads the ring; the
    # inside top of the ring 2 mm above the branch, 7 cm out along it.
    R_WM = np.column_stack([np.cross(h, [0, 0, 1]), h, [0, 0, 1]])
    q = np.asarray(branch.root) + 0.07 * d
    drop = mug_info.handle_radius - mug_info.handle_tube_radius - branch.radius / np.cos(np.radians(30)) - 0.002
    p_WM = q - np.array([0, 0, drop]) - R_WM @ np.asarray(mug_info.handle_center)
    plant.SetFreeBodyPose(pc, mug, RigidTransform(RotationMatrix(R_WM), p_WM))
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(4.5)
    print(f"mug hang: RTF {4.5 / (time.perf_counter() - t0):.2f}")
    X_WM = plant.EvalBodyPoseInWorld(pc, mug)
    V = plant.EvalBodySpatialVelocityInWorld(pc, mug)
    # Still threaded on the branch, clear of the table, at rest, with handle–branch hydroelastic contact.
    rel = X_WM @ np.asarray(mug_info.handle_center) - np.asarray(branch.root)
    s = rel @ d
    assert 0.0 < s < branch.length
    assert np.linalg.norm(rel - s * d) < mug_info.handle_radius
    assert X_WM.translation()[2] > TABLE_TOP + 0.05
    assert np.linalg.norm(V.translational()) < 0.005
    assert plant.get_contact_results_output_port().Eval(pc).num_hydroelastic_contacts() >= 1


def test_visuals_render_in_their_colour(objects_root):
    """RenderEngineVtk loads every .obj and its .mtl colour (seen from above, at the object's centre)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(_plant_config(), builder)
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    names = object_names()
    for i, name in enumerate(names):
        instance = _parser(plant).AddModels(url=object_sdf_url(name))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("body", instance), RigidTransform([0.5 * i, 0, 0]))
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    camera = ColorRenderCamera(
        RenderCameraCore("vtk", CameraInfo(32, 32, np.pi / 6), ClippingRange(0.01, 10.0), RigidTransform())
    )
    for i, name in enumerate(names):
        info = object_info(name)
        X_WC = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.5 * i, 0.0, info.aabb_max[2] + 0.3])  # looks down
        image = query.RenderColorImage(camera, scene_graph.world_frame_id(), X_WC)
        rgb = np.asarray(image.data)[16, 16, :3] / 255.0
        expected = np.asarray(info.rgb)
        np.testing.assert_allclose(rgb / rgb.max(), expected / expected.max(), atol=0.08, err_msg=name)


def test_objects_rest_on_table_and_stack(objects_root):
    """Every free object placed at z = table top stays put; a cookie box lowered into a bowl on a plate
    rests there (the PrepareTable stack)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(_plant_config(), builder)
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    plant.RegisterCollisionGeometry(
        plant.world_body(), RigidTransform([1.5, 0.0, TABLE_TOP - 0.025]), Box(4.0, 1.0, 0.05), "table", props
    )
    names = [n for n in object_names() if object_info(n).kind != "mug_tree"]
    bodies = {}
    for name in names + ["stack_plate", "stack_bowl", "stack_box"]:
        source = {"stack_plate": "plate", "stack_bowl": "bowl", "stack_box": "cookie_box"}.get(name, name)
        parser = _parser(plant)
        parser.SetAutoRenaming(True)
        bodies[name] = plant.GetBodyByName("body", parser.AddModels(url=object_sdf_url(source))[0])
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    X0 = {name: RigidTransform(RollPitchYaw(0, 0, 0.2 * i), [0.3 * i, 0.0, TABLE_TOP]) for i, name in enumerate(names)}
    x_stack = 0.3 * len(names)
    bowl_floor = object_info("plate").height + object_info("bowl").bottom_thickness
    X0["stack_plate"] = RigidTransform([x_stack, 0.0, TABLE_TOP])
    X0["stack_bowl"] = RigidTransform([x_stack, 0.0, TABLE_TOP + object_info("plate").height + 0.002])
    X0["stack_box"] = RigidTransform(RollPitchYaw(0, 0, 0.4), [x_stack, 0.0, TABLE_TOP + bowl_floor + 0.005])
    for name, X in X0.items():
        plant.SetFreeBodyPose(pc, bodies[name], X)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(1.5)
    print(f"{len(X0)} objects resting: RTF {1.5 / (time.perf_counter() - t0):.2f}")
    z_expected = {"stack_bowl": TABLE_TOP + object_info("plate").height, "stack_box": TABLE_TOP + bowl_floor}
    for name, body in bodies.items():
        X = plant.EvalBodyPoseInWorld(pc, body)
        p = X.translation()
        assert np.linalg.norm(p[:2] - X0[name].translation()[:2]) < 0.003, name
        # On the table, on the plate, on the bowl's floor: not sunk, not floating.
        print(f"  {name}: dz {1e3 * (p[2] - z_expected.get(name, TABLE_TOP)):+.3f} mm")
        assert p[2] == pytest.approx(z_expected.get(name, TABLE_TOP), abs=0.0005), name
        assert X.rotation().matrix()[2, 2] > np.cos(np.radians(1.0)), name
        assert np.linalg.norm(plant.EvalBodySpatialVelocityInWorld(pc, body).translational()) < 0.005, name
