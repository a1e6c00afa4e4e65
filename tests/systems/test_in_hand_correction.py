"""The InHandCorrection system: a hold before the object–object segment, then, fed a synthetic depth image of
a mug turned 8° in the hand, a re-aimed plan that puts the mug where the original plan put it (or, looked at
before its carry, the carry planned again with the mug where it sits and nothing re-aimed)."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import PointCloud
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from h2a_drake.assets.objects import sample_points
from h2a_drake.planning.collision_world import build_collision_world
from h2a_drake.planning.distance_field import batch_kinematics
from h2a_drake.planning.in_hand import rotation_deg
from h2a_drake.planning.kinematics import ik_dls
from h2a_drake.planning.perception import ObjectEstimate, PerceptionResult
from h2a_drake.planning.phases import PhasePlan, PhaseRequest, PlanResult
from h2a_drake.planning.scenes import Q_LOW_REACH, table_cloud
from h2a_drake.systems.in_hand_correction import InHandCorrection, InHandCorrectionParams
from h2a_drake.video.geometry import so3_exp

W, H, F = 640, 480, 520.0


def _pose(rotvec, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = so3_exp(np.asarray(rotvec, float)[None])[0]
    X[:3, 3] = p
    return X


def _depth_image(points_W: np.ndarray, X_WC: np.ndarray) -> ImageDepth32F:
    """A synthetic depth image (project-made: pinhole projection with a z-buffer, no renderer) of points."""
    P = (points_W - X_WC[:3, 3]) @ X_WC[:3, :3]
    u = np.round(F * P[:, 0] / P[:, 2] + W / 2).astype(int)
    v = np.round(F * P[:, 1] / P[:, 2] + H / 2).astype(int)
    ok = (P[:, 2] > 0.1) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    depth = np.full((H, W), np.inf, np.float32)
    np.minimum.at(depth, (v[ok], u[ok]), P[ok, 2].astype(np.float32))
    image = ImageDepth32F(W, H)
    image.mutable_data[:, :, 0] = depth
    return image


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    X[:3, 3] = eye
    return X


@pytest.fixture(scope="module")
def setup():
    kin = batch_kinematics(build_collision_world(None))
    q_grasp = Q_LOW_REACH.copy()
    q_hold = q_grasp + np.array([0.0, -0.25, 0.0, 0.1, 0.0, 0.15, 0.0])
    X_grasp, X_hold = kin.tcp_pose(np.stack([q_grasp, q_hold]))
    # The mug 10 cm ahead of the TCP, upright in W at the grasp; the plan's hang moves it 10 cm and 5 cm down.
    X_EO_plan = np.eye(4)
    X_EO_plan[:3, :3] = X_grasp[:3, :3].T
    X_EO_plan[:3, 3] = [0.0, 0.0, 0.10]
    targets = np.repeat(X_hold[None], 8, axis=0)
    targets[:, :3, 3] += np.linspace(0.0, 1.0, 8)[:, None] * [0.0, -0.10, -0.05]
    q_path, res = ik_dls(kin, targets, np.repeat(q_hold[None], 8, axis=0), iterations=100)
    assert res.max() < 1e-3
    back = np.repeat(kin.tcp_pose(q_path[-1:]), 3, axis=0)
    back[:, 2, 3] += np.linspace(0.0, 0.06, 3)
    q_back, _ = ik_dls(kin, back, np.repeat(q_path[-1:], 3, axis=0), iterations=100)
    X_WO_seen = X_grasp @ X_EO_plan
    # Where the mug really sits: turned 8° about the closing axis y_E and 5 mm off.
    delta_E = _pose([0.0, np.radians(8.0), 0.0], [0.004, 0.0, 0.003])
    X_WO_true = X_hold @ delta_E @ X_EO_plan
    dense = sample_points("mug", 40000, seed=3)
    X_WC = _look_at(X_WO_true[:3, 3] + [0.5, 0.35, 0.35], X_WO_true[:3, 3])
    depth = _depth_image(dense @ X_WO_true[:3, :3].T + X_WO_true[:3, 3], X_WC)

    def timed(name, q, dt=0.4):
        return PhasePlan(name, dt * np.arange(len(q)), np.asarray(q), -0.03, "test", 0.05)

    plan = PlanResult(True, "ok", [timed("lift_mug", [q_grasp, q_hold], 1.0), timed("hang", q_path),
                                   PhasePlan("release_mug", 0.4 * np.arange(3), q_back, 0.08, "test", 0.05)])
    requests = [PhaseRequest("lift_mug", "interaction", np.stack([q_grasp, q_hold]), hand_width=-0.03,
                             exclude=("mug",), attached="mug"),
                PhaseRequest("hang", "interaction", q_path, hand_width=-0.03, exclude=("mug", "tree"),
                             robot_exclude=("mug",), attached="mug"),
                PhaseRequest("release_mug", "interaction", q_back, hand_width=0.08, exclude=("mug", "tree"))]
    model_W = sample_points("mug", 3000, seed=0) @ X_WO_seen[:3, :3].T + X_WO_seen[:3, 3]
    seen = ObjectEstimate("mug", X_WO_seen, model_W.mean(axis=0), model_W, 0.0, 0.0)
    table_points = table_cloud(np.random.default_rng(0), 20000)
    table = PointCloud(len(table_points))
    table.mutable_xyzs()[:] = table_points.T
    inputs = {"plan": plan, "plan_request": requests, "plan_alternatives": [], "scene_cloud": table,
              "object_clouds": {"mug": model_W}, "perception": PerceptionResult(np.zeros((0, 3)), None,
                                                                               {"mug": seen}, np.zeros((0, 3))),
              "camera0.depth_image": depth, "camera0.X_WC": RigidTransform(RotationMatrix(X_WC[:3, :3]), X_WC[:3, 3]),
              "camera0.intrinsics": CameraInfo(W, H, F, F, W / 2 - 0.5, H / 2 - 0.5),
              "arm.state_estimated": np.concatenate([q_hold, np.zeros(7)])}
    return {"kin": kin, "inputs": inputs, "plan": plan, "X_EO_plan": X_EO_plan, "delta_E": delta_E,
            "X_WO_true": X_WO_true}


def _context(dut, inputs):
    context = dut.CreateDefaultContext()
    for name, value in inputs.items():
        if dut.HasInputPort(name):
            dut.GetInputPort(name).FixValue(context, value)
    return context


def _same(a, b) -> bool:
    """Phase lists with the same names, times and configurations (ports hand out copies)."""
    return len(a) == len(b) and all(x.name == y.name and np.array_equal(x.t, y.t) and np.array_equal(x.q, y.q)
                                    for x, y in zip(a, b))


PARAMS = InHandCorrectionParams(objects=[("mug", "mug")], looks=("hang",))


def _look_at_the_turned_mug(dut, context):
    """Forces the look; asserts it measured the mug's 8° and corrected the plan: (report, plan, its names)."""
    dut.ExecuteForcedEvents(context)
    (report,) = dut.GetOutputPort("corrections").Eval(context)
    assert report["corrected"], report["reason"]
    assert report["estimate"]["correction_deg"] == pytest.approx(8.0, abs=1.0)
    plan = dut.GetOutputPort("plan").Eval(context)
    return report, plan, [p.name for p in plan.phases]


def test_a_hold_comes_before_the_segment_and_nothing_else_changes(setup):
    for off in (dc.replace(PARAMS, enabled=False), dc.replace(PARAMS, looks=())):  # off, or no look named
        dut = InHandCorrection(off)
        context = _context(dut, setup["inputs"])
        assert _same(dut.GetOutputPort("plan").Eval(context).phases, setup["plan"].phases)
        assert dut.observation_times(context, 0.08) == []
    dut = InHandCorrection(PARAMS)
    context = _context(dut, setup["inputs"])
    plan = dut.GetOutputPort("plan").Eval(context)
    assert [p.name for p in plan.phases] == ["lift_mug", "observe_mug", "hang", "release_mug"]
    hold = plan.phases[1]
    assert np.allclose(hold.q, setup["plan"].phases[0].q[-1]) and hold.t[-1] == pytest.approx(PARAMS.dwell_s)
    assert _same([plan.phases[0], plan.phases[2]], setup["plan"].phases[:2])
    # The hand closes first (0.8 s and 0.3 s settling, the lift's width differs from the open 0.08), 1 s of
    # lift, then 0.4 s into the hold.
    assert dut.observation_times(context, 0.08) == pytest.approx([0.8 + 0.3 + 1.0 + PARAMS.observe_after_s])


@pytest.mark.parametrize("anchored", [False, True])
def test_the_re_aimed_plan_puts_the_turned_mug_where_the_plan_put_it(setup, anchored):
    p_anchor = np.array([0.06, 0.0, 0.05])  # a point on the mug (its frame), e.g. the handle's hole
    params = dc.replace(PARAMS, anchors={"hang": tuple(p_anchor)} if anchored else {})
    dut = InHandCorrection(params)
    context = _context(dut, setup["inputs"])
    report, plan, names = _look_at_the_turned_mug(dut, context)
    assert names[:2] == ["lift_mug", "observe_mug"] and "hang" in names and names[-1] == "release_mug"
    assert _same(plan.phases[:1], setup["plan"].phases[:1])  # what has been executed is unchanged
    assert dut.observation_times(context, 0.08) == []  # the one hold is done
    kin = setup["kin"]
    old_end = kin.tcp_pose(setup["plan"].phases[1].q[-1:])[0] @ setup["X_EO_plan"]  # the mug where planned
    X_WE_new = kin.tcp_pose(plan.phases[names.index("hang")].q[-1:])[0]
    X_EO_true = setup["delta_E"] @ setup["X_EO_plan"]
    new_end = X_WE_new @ X_EO_true
    if not anchored:
        assert np.linalg.norm(new_end[:3, 3] - old_end[:3, 3]) < 0.003
        assert rotation_deg(new_end[:3, :3].T @ old_end[:3, :3]) < 1.0
    else:
        # The hand keeps the planned orientation; the anchor point lands where it was planned.
        X_WE_old = kin.tcp_pose(setup["plan"].phases[1].q[-1:])[0]
        assert rotation_deg(X_WE_new[:3, :3].T @ X_WE_old[:3, :3]) < 0.5
        a_old = old_end[:3, :3] @ p_anchor + old_end[:3, 3]
        a_new = new_end[:3, :3] @ p_anchor + new_end[:3, 3]
        assert np.linalg.norm(a_new - a_old) < 0.003
        assert report["anchor_shift_cm"] > 0.3


def test_a_mug_out_of_view_leaves_the_plan_as_it_was(setup):
    inputs = dict(setup["inputs"])
    empty = ImageDepth32F(W, H)
    empty.mutable_data[:] = np.inf
    inputs["camera0.depth_image"] = empty
    dut = InHandCorrection(PARAMS)
    context = _context(dut, inputs)
    before = [p.name for p in dut.GetOutputPort("plan").Eval(context).phases]
    dut.ExecuteForcedEvents(context)
    (report,) = dut.GetOutputPort("corrections").Eval(context)
    assert not report["corrected"] and "not measured" in report["reason"]
    assert [p.name for p in dut.GetOutputPort("plan").Eval(context).phases] == before


def test_a_look_before_the_carry_plans_the_carry_again_with_the_tool_where_it_hangs_and_re_aims_nothing(setup):
    inputs = dict(setup["inputs"])
    plan, requests = setup["plan"], inputs["plan_request"]
    q_lift_end = plan.phases[0].q[-1]
    # A carry from the lift's end, turning the base joint 0.05 rad, to where the hang starts.
    q_hang = np.vstack([q_lift_end + [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], plan.phases[1].q])
    carry = PhasePlan("carry_mug", np.array([0.0, 0.5]), np.stack([q_lift_end, q_hang[0]]), -0.03, "test", 0.05)
    hang = PhasePlan("hang", 0.4 * np.arange(len(q_hang)), q_hang, -0.03, "test", 0.05)
    inputs["plan"] = dc.replace(plan, phases=[plan.phases[0], carry, hang, plan.phases[2]])
    inputs["plan_request"] = [requests[0], PhaseRequest("carry_mug", "free", q_hang[:1], hand_width=-0.03,
                                                        attached="mug"),
                              dc.replace(requests[1], waypoints=q_hang), requests[2]]
    dut = InHandCorrection(dc.replace(PARAMS, looks=("carry_mug",)))
    context = _context(dut, inputs)
    assert [p.name for p in dut.GetOutputPort("plan").Eval(context).phases] == \
        ["lift_mug", "observe_mug", "carry_mug", "hang", "release_mug"]
    _, new, names = _look_at_the_turned_mug(dut, context)
    assert names[:4] == ["lift_mug", "observe_mug", "carry_mug.raise", "carry_mug"] and names[-1] == "release_mug"
    # First straight up by the raise, the hand's orientation kept.
    kin = setup["kin"]
    X0, X1 = kin.tcp_pose(new.phases[2].q[[0, -1]])
    assert X1[2, 3] - X0[2, 3] == pytest.approx(PARAMS.carry_raise_m, abs=0.002)
    assert np.linalg.norm(X1[:2, 3] - X0[:2, 3]) < 0.002 and rotation_deg(X0[:3, :3].T @ X1[:3, :3]) < 1.0
    # Nothing re-aimed: the phases after the carry are the plan's.
    assert _same(new.phases[names.index("hang"):], inputs["plan"].phases[2:])
    assert np.allclose(new.phases[names.index("carry_mug")].q[-1], q_hang[0])
    # The tool rides where it was measured: 8° and 5 mm from the plan's assumption.
    X_EO, _ = dut._get(context).held["mug"]
    X_true = setup["delta_E"] @ setup["X_EO_plan"]
    assert rotation_deg(X_EO[:3, :3].T @ X_true[:3, :3]) < 1.0 and np.linalg.norm(X_EO[:3, 3] - X_true[:3, 3]) < 0.003


def test_a_mug_that_left_the_hand_stops_the_plan_at_the_hold(setup):
    # The mug seen 6 cm farther out along the hand's approach axis than where the hand holds it (it slid out of
    # the pinch), the same turn.
    inputs = dict(setup["inputs"])
    X_hold = setup["kin"].tcp_pose(setup["plan"].phases[0].q[-1:])[0]
    X_low = setup["X_WO_true"].copy()
    X_low[:3, 3] += 0.06 * X_hold[:3, 2]
    dense = sample_points("mug", 40000, seed=3)
    X_WC = _look_at(X_low[:3, 3] + [0.5, 0.35, 0.35], X_low[:3, 3])
    inputs["camera0.depth_image"] = _depth_image(dense @ X_low[:3, :3].T + X_low[:3, 3], X_WC)
    inputs["camera0.X_WC"] = RigidTransform(RotationMatrix(X_WC[:3, :3]), X_WC[:3, 3])
    dut = InHandCorrection(dc.replace(PARAMS, estimate=dc.replace(PARAMS.estimate, max_translation=None)))
    context = _context(dut, inputs)
    dut.ExecuteForcedEvents(context)
    (report,) = dut.GetOutputPort("corrections").Eval(context)
    assert report["lost"] and not report["corrected"] and "left the hand before hang" in report["reason"]
    assert [p.name for p in dut.GetOutputPort("plan").Eval(context).phases] == ["lift_mug", "observe_mug"]
