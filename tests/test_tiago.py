"""TIAGo with the wide gripper (h2a_drake.robots.tiago) and the generalised batched kinematics / planning model."""

from __future__ import annotations

import importlib.metadata
import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from h2a_drake.errors import H2AError
from h2a_drake.planning.ik import forward_kinematics, make_planning_model, solve_pose_ik
from h2a_drake.planning.kinematics import ik_dls
from h2a_drake.robots import tiago
from h2a_drake.robots.tiago import (
    ARM_JOINT_NAMES,
    JOINT_NAMES,
    Q_HOME,
    X_FLANGE_HAND,
    add_tiago,
    fit_primitives,
    prepare_tiago,
    set_tiago_pd_gains,
    tiago_source_dir,
)

#: The arm lowered into the base (collides with and without the filters).
HAND_IN_BASE = np.array([0.0, 0.0, 0.0, 0.0, 0.2, -1.2, 1.0, 0.4, 0.5, 0.6, 0.1])
R_DOWN = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))  # TCP approach axis pointing down
R_FORWARD = RotationMatrix(RollPitchYaw(0.0, np.pi / 2, 0.0))  # approach along +x
TABLE_Z = 0.75  # a table top's height above the floor the base stands on


@pytest.fixture(scope="module")
def prepared_tmp(tmp_path_factory):
    out = tmp_path_factory.mktemp("models") / "tiago"
    prepare_tiago(progress=False, out_dir=out)
    return out


@pytest.fixture(scope="module")
def model():
    return make_planning_model(robot="tiago")


@pytest.fixture(scope="module")
def kin(model):
    return model.batched_kinematics()


def _station(filters: bool = True, **kwargs):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    handles = add_tiago(plant, scene_graph if filters else None, **kwargs)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    return plant, handles, plant.GetMyMutableContextFromRoot(context)


def _set(plant, handles, pc, q_chain, width=0.14):
    q = plant.GetPositions(pc).copy()
    q[handles.q_indices(plant)] = q_chain
    if handles.hand is not None:
        for n in handles.finger_joint_names:
            q[plant.GetJointByName(n, handles.hand).position_start()] = 0.5 * width
    plant.SetPositions(pc, q)


def _penetrations(plant, pc):
    query = plant.get_geometry_query_input_port().Eval(pc)
    inspector = query.inspector()
    body = lambda geometry: plant.GetBodyFromFrameId(inspector.GetFrameId(geometry)).name()  # noqa: E731
    return [(body(p.id_A), body(p.id_B)) for p in query.ComputePointPairPenetration()]


# ---------------------------------------------------------------------------------------------------- preparation


def test_prepare_is_idempotent_stamped_and_atomic(prepared_tmp):
    out = prepared_tmp
    stamp = json.loads((out / "stamp.json").read_text())
    assert stamp["source"] == "example-robot-data"
    assert stamp["source_version"] == importlib.metadata.version("example-robot-data")
    assert stamp["converter_version"] == tiago.TIAGO_CONVERTER_VERSION
    assert len(stamp["source_hash"]) == 64 and stamp["meshes"]
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    assert prepare_tiago(progress=False, out_dir=out) == out  # up to date: nothing rewritten
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == mtimes
    source_hash = tiago._source_hash(tiago_source_dir())
    assert stamp["source_hash"] == source_hash and tiago._is_up_to_date(out, source_hash)
    srdf = (out / "tiago.srdf").read_bytes()
    (out / "tiago.srdf").unlink()  # an output missing, or another converter version -> not up to date
    assert not tiago._is_up_to_date(out, source_hash)
    (out / "tiago.srdf").write_bytes(srdf)
    assert tiago._is_up_to_date(out, source_hash) and not tiago._is_up_to_date(out, "0" * 64)
    leftovers = [p.name for p in out.parent.iterdir() if p.name.startswith(".tiago.") and p.is_dir()]
    assert leftovers == [] and not (out / ".reference").exists()


def test_generated_urdfs_use_obj_visuals_and_primitive_collisions_only(prepared_tmp):
    n_collisions = 0
    for name in ("tiago_base.urdf", "tiago_torso.urdf", "tiago_arm.urdf"):
        root = ET.parse(prepared_tmp / name).getroot()
        for col in root.iter("collision"):
            (shape,) = list(col.find("geometry"))
            assert shape.tag in ("box", "cylinder", "sphere"), (name, col.get("name"), shape.tag)
            n_collisions += 1
        for mesh in root.iter("mesh"):
            assert mesh.get("filename").startswith("package://h2a_models/generated/tiago/meshes/")
            assert mesh.get("filename").endswith(".obj")
            assert (prepared_tmp / mesh.get("filename").split("generated/tiago/", 1)[1]).is_file()
    assert n_collisions >= 18
    obj = next((prepared_tmp / "meshes").glob("arm_arm_3.obj")).read_text()
    assert "\nvn " in obj and "\nf " in obj  # VTK needs normals
    srdf = ET.parse(prepared_tmp / "tiago.srdf").getroot()
    reasons = {e.get("reason") for e in srdf.iter("disable_collisions")}
    assert {"Adjacent", "Default"} <= reasons


def test_source_missing_gives_one_line_error(monkeypatch):
    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(tiago.importlib_metadata, "distribution", missing)
    with pytest.raises(H2AError, match="TIAGo model source not found: install the PyPI package example-robot-data"):
        tiago_source_dir()


def test_fitted_primitives_enclose_the_source_collision_meshes_in_the_link_frame():
    """Every vertex of each source collision mesh lies inside its primitives, and the primitives sit where the
    link's visual mesh is (the .dae files' Y_UP label, if applied, would turn them away from it)."""
    src = tiago_source_dir()
    for link in ("arm_1", "arm_3", "arm_4", "arm_5"):
        V, F = tiago._read_mesh(src / "meshes/arm" / f"{link}_collision.dae")
        prims = fit_primitives(V, F)
        inside = np.zeros(len(V), bool)
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for p in prims:
            X = np.asarray(p["X"])
            Q = (V - X[:3, 3]) @ X[:3, :3]  # vertices in the primitive's frame
            if p["shape"] == "box":
                half = 0.5 * np.asarray(p["size"])
                inside |= np.all(np.abs(Q) <= half + 1e-9, axis=1)
                corners = np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(3, -1).T
            elif p["shape"] == "cylinder":
                inside |= (np.hypot(Q[:, 0], Q[:, 1]) <= p["radius"] + 1e-9) & \
                    (np.abs(Q[:, 2]) <= 0.5 * p["length"] + 1e-9)
                r, h = p["radius"], 0.5 * p["length"]
                corners = np.array(np.meshgrid([-r, r], [-r, r], [-h, h])).reshape(3, -1).T
            else:
                inside |= np.linalg.norm(Q, axis=1) <= p["radius"] + 1e-9
                corners = np.array(np.meshgrid(*[[-p["radius"], p["radius"]]] * 3)).reshape(3, -1).T
            W = corners @ X[:3, :3].T + X[:3, 3]
            lo, hi = np.minimum(lo, W.min(axis=0)), np.maximum(hi, W.max(axis=0))
        assert inside.all(), link
        Vv, _ = tiago._read_mesh(src / "meshes/arm" / f"{link}.stl")
        vlo, vhi = Vv.min(axis=0), Vv.max(axis=0)
        overlap = np.prod(np.clip(np.minimum(hi, vhi) - np.maximum(lo, vlo), 0.0, None))
        assert overlap / np.prod(vhi - vlo) > 0.8, link


def test_fit_primitives_splits_an_l_shape():
    import trimesh

    # An L of two 10 x 2 x 2 cm bars: one enclosing primitive takes >= 10 x 10 x 2 cm; two take the bars.
    bars = [trimesh.creation.box([0.1, 0.02, 0.02], trimesh.transformations.translation_matrix([0.05, 0.01, 0.01])),
            trimesh.creation.box([0.02, 0.1, 0.02], trimesh.transformations.translation_matrix([0.01, 0.05, 0.01]))]
    L = trimesh.util.concatenate(bars)
    fits = fit_primitives(np.asarray(L.vertices), np.asarray(L.faces))
    assert len(fits) == 2
    assert sum(f["volume"] for f in fits) < 0.5 * 0.1 * 0.1 * 0.02
    single = fit_primitives(np.asarray(bars[0].vertices), np.asarray(bars[0].faces))
    assert len(single) == 1 and single[0]["shape"] == "box"
    assert np.allclose(sorted(single[0]["size"]), [0.02, 0.02, 0.1])


# ---------------------------------------------------------------------------------------------------- the plant


def test_plant_has_the_expected_joints_actuators_and_mount():
    plant, h, pc = _station()
    assert [plant.num_positions(m) for m in h.instances] == [3, 1, 7, 2]
    assert plant.num_positions() == 13 and plant.num_actuators() == 13
    assert [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices()] == \
        list(JOINT_NAMES) + list(h.finger_joint_names)
    kinds = [j.type_name() for j in h.joints(plant)]
    assert kinds == ["prismatic", "prismatic", "revolute", "prismatic"] + ["revolute"] * 7
    assert np.array_equal(h.q_indices(plant), np.arange(11))  # chain order = position order
    for name in tiago.HEAD_JOINT_NAMES:
        assert plant.GetJointByName(name).num_positions() == 0  # held
    torso = plant.GetJointByName("torso_lift_joint")
    assert torso.position_lower_limits()[0] == 0.0 and torso.position_upper_limits()[0] == pytest.approx(0.35)
    arm1 = plant.GetJointByName("arm_1_joint")
    assert arm1.position_upper_limits()[0] == pytest.approx(2.74889357189)
    # The gripper's E: approach +z along the flange's +x, closing +y along the flange's +z, 0.1399 m out.
    _set(plant, h, pc, Q_HOME)
    X_FE = plant.CalcRelativeTransform(pc, h.flange_frame, h.ee_frame)
    R_FE = X_FE.rotation().matrix()
    assert np.allclose(R_FE[:, 2], [1, 0, 0]) and np.allclose(R_FE[:, 1], [0, 0, 1])
    assert np.allclose(X_FE.translation(), [X_FLANGE_HAND.translation()[0] + 0.135, 0, 0])
    assert 60.0 < plant.CalcTotalMass(pc) < 75.0  # TIAGo ~ 65 kg with its arm
    # X_WBase places the base; the base coordinates move it.
    plant2, h2, pc2 = _station(X_WBase=RigidTransform(RotationMatrix.MakeZRotation(0.5), [1.0, 2.0, -0.75]))
    _set(plant2, h2, pc2, np.concatenate([[0.3, 0.0, 0.2], Q_HOME[3:]]))
    X = plant2.CalcRelativeTransform(pc2, plant2.world_frame(), plant2.GetFrameByName("base_footprint"))
    assert np.allclose(X.translation(), [1.0 + 0.3 * np.cos(0.5), 2.0 + 0.3 * np.sin(0.5), -0.75])
    assert RollPitchYaw(X.rotation()).yaw_angle() == pytest.approx(0.7)


def test_home_is_free_of_self_collision_with_the_filters_and_collisions_are_still_found():
    plant, h, pc = _station(filters=True)
    _set(plant, h, pc, Q_HOME)
    assert _penetrations(plant, pc) == []
    query = plant.get_geometry_query_input_port().Eval(pc)
    assert min(p.distance for p in query.ComputeSignedDistancePairwiseClosestPoints(0.05)) > 0.015
    _set(plant, h, pc, HAND_IN_BASE)
    hits = {frozenset(p) for p in _penetrations(plant, pc)}
    assert frozenset(("base_link", "wide_base")) in hits
    raw, h_raw, pc_raw = _station(filters=False)  # without the SRDF filters the home pose collides
    _set(raw, h_raw, pc_raw, Q_HOME)
    assert frozenset(("torso_fixed_column_link", "torso_lift_link")) in {frozenset(p) for p in _penetrations(raw, pc_raw)}


def test_head_tilt_turns_the_camera_down():
    def camera_axis(head):
        plant, h, pc = _station(head=head)
        X = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("xtion_rgb_optical_frame"))
        return X.rotation().matrix()[:, 2]

    level, default, steep = camera_axis((0.0, 0.0)), camera_axis(tiago.HEAD_Q), camera_axis((0.0, -1.0))
    assert abs(level[2]) < 1e-6 and level[0] > 0.99  # the source's pi/2 has 11 digits
    assert steep[2] < default[2] < -0.5
    with pytest.raises(H2AError, match="head must be"):
        _station(head=(0.0, float("nan")))


def test_pd_gains_hold_the_home_pose_in_a_discrete_plant():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import ConstantVectorSource

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.002)
    h = add_tiago(plant, scene_graph)
    set_tiago_pd_gains(plant, h)
    for m in h.instances:
        plant.set_gravity_enabled(m, False)  # a compensated robot, as the station does for the Panda
    plant.Finalize()
    desired = {h.base: Q_HOME[:3], h.torso: Q_HOME[3:4], h.arm: Q_HOME[4:], h.hand: [0.05, 0.05]}
    for m, q in desired.items():
        src = builder.AddSystem(ConstantVectorSource(np.concatenate([q, np.zeros(len(q))])))
        builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(m))
    diagram = builder.Build()
    sim = Simulator(diagram)
    pc = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    start = Q_HOME.copy()
    start[[0, 3, 5]] += [0.05, 0.03, 0.1]  # off target: base 5 cm, torso 3 cm, arm_2 0.1 rad
    _set(plant, h, pc, start, width=0.1)
    sim.AdvanceTo(1.0)
    q = plant.GetPositions(pc)[h.q_indices(plant)]
    assert np.abs(q - Q_HOME).max() < 2e-3


# ---------------------------------------------------------------------------------------------------- kinematics


def test_batched_fk_jacobian_and_body_poses_agree_with_drake(model, kin):
    plant, ctx = model.plant, model.context
    assert kin.num_joints == 11 and kin.joint_names == JOINT_NAMES
    assert kin.prismatic is not None and list(kin.prismatic[:4]) == [True, True, False, True]
    rng = np.random.default_rng(0)
    Q = rng.uniform(kin.lower, kin.upper, (8, 11))
    X = kin.tcp_pose(Q)
    _, J = kin.tcp_jacobian(Q)
    names = sorted(kin.body_link)
    B = kin.body_poses(Q, names)
    open_q = plant.GetPositionUpperLimits()[model.finger_q_indices]
    for q, Xq, Jq, Bq in zip(Q, X, J, B):
        assert np.allclose(forward_kinematics(model, q).GetAsMatrix4(), Xq, atol=1e-9, rtol=0)
        Jd = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kQDot, model.ee_frame, np.zeros(3),
                                               plant.world_frame(), plant.world_frame())
        assert np.allclose(Jd[:, model.arm_q_indices], Jq, atol=1e-9, rtol=0)
        full = plant.GetPositions(ctx).copy()
        full[model.finger_q_indices] = open_q
        plant.SetPositions(ctx, full)
        for n, Xb in zip(names, Bq):
            assert np.allclose(plant.EvalBodyPoseInWorld(ctx, plant.GetBodyByName(n)).GetAsMatrix4(), Xb,
                               atol=1e-9, rtol=0), n
    assert {"wide_base", "base_link", "head_2_link", "torso_lift_link"} <= set(names)
    assert kin.body_link["base_link"] == 3 and kin.body_link["head_2_link"] == 4 and kin.body_link["wide_base"] == 11


def test_panda_planning_model_batched_kinematics_matches_drake():
    model = make_planning_model()
    kin = model.batched_kinematics(finger_width=0.08)
    assert kin.num_joints == 7 and kin.axes is None  # the Panda keeps the original fast path
    Q = np.random.default_rng(2).uniform(kin.lower, kin.upper, (4, 7))
    for q, Xq in zip(Q, kin.tcp_pose(Q)):
        assert np.allclose(forward_kinematics(model, q).GetAsMatrix4(), Xq, atol=1e-9, rtol=0)
    assert model.panda is model.handles and model.kind == "panda"
    with pytest.raises(H2AError, match="unknown robot kind 'ur5'"):
        make_planning_model(robot="ur5")


def _targets():
    """Table-top grasps: 0.75 m in front of the base at table height, and 1.9 m out (the base must move)."""
    return np.array([
        RigidTransform(R_DOWN, [0.75, 0.0, TABLE_Z + 0.05]).GetAsMatrix4(),
        RigidTransform(RotationMatrix.MakeZRotation(0.8) @ R_DOWN, [0.70, -0.25, TABLE_Z + 0.10]).GetAsMatrix4(),
        RigidTransform(R_FORWARD, [0.75, 0.15, TABLE_Z + 0.08]).GetAsMatrix4(),
        RigidTransform(R_DOWN, [1.9, 0.6, TABLE_Z + 0.05]).GetAsMatrix4(),
        RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2) @ R_FORWARD, [0.2, 1.6, TABLE_Z + 0.1]).GetAsMatrix4(),
    ])


def test_dls_ik_reaches_table_top_poses_including_by_moving_the_base(model, kin):
    T = _targets()
    q0 = np.tile(Q_HOME, (len(T), 1))
    weights = np.array([20.0, 20.0, 20.0, 5.0] + [1.0] * 7)  # prefer the arm, then the torso, then the base
    q, res = ik_dls(kin, T, q0, iterations=150, joint_weights=weights)
    assert res.max() < 1e-3, res
    assert np.all(q >= kin.lower) and np.all(q <= kin.upper)
    for qi, Ti in zip(q, T):
        assert np.allclose(forward_kinematics(model, qi).GetAsMatrix4(), Ti, atol=2e-3)
    assert np.linalg.norm(q[3, :2]) > 0.8 and np.linalg.norm(q[4, :2]) > 0.6  # out of the arm's reach: it drives
    # With the base weighted so heavily that it cannot move: the torso and arm alone reach the near targets
    # (0.75 m in front of the base at table height), not the far ones.
    locked = np.array([1e9, 1e9, 1e9, 5.0] + [1.0] * 7)
    q_locked, res_locked = ik_dls(kin, T, q0, iterations=150, joint_weights=locked)
    assert np.abs(q_locked[:, :3]).max() < 1e-3
    assert res_locked[:3].max() < 1e-3 and res_locked[3:].min() > 0.3


def test_dls_ik_success_rate_on_random_table_top_grasps(kin):
    rng = np.random.default_rng(0)
    n = 40
    p = np.stack([rng.uniform(0.55, 0.85, n), rng.uniform(-0.3, 0.3, n), TABLE_Z + rng.uniform(0.03, 0.25, n)], 1)
    T = np.repeat(np.eye(4)[None], n, axis=0)
    for i in range(n):
        R = RotationMatrix.MakeZRotation(rng.uniform(-np.pi, np.pi)) @ R_DOWN if i % 2 == 0 else \
            RotationMatrix.MakeZRotation(rng.uniform(-0.5, 0.5)) @ R_FORWARD
        T[i, :3, :3] = R.matrix()
    T[:, :3, 3] = p
    weights = np.array([20.0, 20.0, 20.0, 5.0] + [1.0] * 7)
    best = np.full(n, np.inf)
    for s in range(6):  # home, then five seeds around it
        q0 = np.tile(Q_HOME, (n, 1))
        if s:
            q0[:, 4:] += rng.normal(0.0, 0.5 + 0.1 * s, (n, 7))
        _, res = ik_dls(kin, T, q0, iterations=100, joint_weights=weights)
        best = np.minimum(best, res)
    assert np.mean(best < 1e-3) >= 0.9


def test_drake_ik_on_tiago_moves_base_torso_and_arm(model):
    X = RigidTransform(R_DOWN, [1.4, -0.3, TABLE_Z + 0.05])
    q, ok, residual = solve_pose_ik(model, X, Q_HOME, finger_width=0.1)
    assert ok and residual < 5e-3 and q.shape == (11,)
    assert np.linalg.norm(q[:2]) > 0.3
    assert not model.in_self_collision(q, finger_width=0.1)


def test_ik_dls_rejects_bad_weights(kin):
    with pytest.raises(ValueError, match="joint_weights"):
        ik_dls(kin, _targets()[:1], Q_HOME[None], joint_weights=np.zeros(11))


def test_shipped_wide_prior_loads_for_the_wide_gripper_only():
    from h2a_drake.paths import MODELS_DIR
    from h2a_drake.priors.checkpoint import load_prior

    folder = MODELS_DIR / "priors" / "wide_agent_object"
    prior = load_prior(folder / "prior", kind="agent_object", hand=tiago.HAND_KIND)
    assert prior.meta["data_label"] == "simulated-grasps"
    assert prior.meta["command"].startswith("h2a train configs/priors/wide_agent_object.yaml")
    with pytest.raises(H2AError, match="not 'panda'"):
        load_prior(folder / "prior", kind="agent_object", hand="panda")


def test_models_prepare_command_prepares_tiago(tmp_path, monkeypatch, capsys):
    from h2a_drake.commands import sim

    calls = []

    def fake_prepare(force=False):
        calls.append(force)
        return tmp_path / "tiago"

    monkeypatch.setattr(tiago, "prepare_tiago", fake_prepare)
    monkeypatch.setattr("h2a_drake.robots.panda.prepare_panda", lambda force=False: tmp_path / "panda")
    monkeypatch.setattr("h2a_drake.assets.objects.prepare_objects", lambda force=False: tmp_path / "objects")

    class Args:
        force = True

    assert sim._run_models_prepare(Args()) == 0 and calls == [True]
    assert os.fspath(tmp_path / "tiago") in capsys.readouterr().out
