"""PriorSampler and Steering systems: tiny diagrams with fixed inputs (untrained priors: plumbing, not skill)."""

import numpy as np
import pytest
import torch
from pydrake.math import RigidTransform
from pydrake.perception import PointCloud

from h2a_drake.priors.model import PriorConfig, TrajectoryPrior
from h2a_drake.steering.compose import ComposeParams, InteractionPhase
from h2a_drake.steering.smc import SteeringParams
from h2a_drake.systems.prior_sampler import PriorSampler, PriorSet
from h2a_drake.systems.steering import Steering, SteeringSystemParams


def _priors():
    torch.manual_seed(0)
    ao = TrajectoryPrior(PriorConfig(kind="agent_object", hand="panda")).eval()
    oo = TrajectoryPrior(PriorConfig(kind="object_object")).eval()
    # Centre the untrained priors' outputs near plausible poses: a grasp 10 cm above the cup, a pose above the bowl.
    ao.set_normalizer(torch.tensor([0, 0, 0.10, 1, 0, 0, 0, -1, 0, 0.04]), torch.full((10,), 0.01))
    oo.set_normalizer(torch.tensor([0, 0.1, 0.15, 1, 0, 0, 0, 1, 0]), torch.full((9,), 0.01))
    return ao, oo


def _scene():
    rng = np.random.default_rng(0)
    cup = rng.normal([0.5, 0.15, 0.05], [0.02, 0.02, 0.02], (300, 3))
    bowl = rng.normal([0.55, -0.15, 0.03], [0.04, 0.04, 0.01], (300, 3))
    table = np.column_stack([rng.uniform(0.2, 0.9, 3000), rng.uniform(-0.5, 0.5, 3000), np.zeros(3000)])
    clouds = {"container": cup, "bowl": bowl}
    poses = {"container": RigidTransform([0.5, 0.15, 0.0]), "bowl": RigidTransform([0.55, -0.15, 0.0])}
    return table, clouds, poses


PHASES = [InteractionPhase("grasp", "agent_object", "container"),
          InteractionPhase("pour", "object_object", "container", "bowl")]


def _bound(clouds, poses):
    sampler = PriorSampler(PHASES, list(_priors()), seed=0)
    ctx = sampler.CreateDefaultContext()
    sampler.GetInputPort("object_clouds").FixValue(ctx, clouds)
    sampler.GetInputPort("object_poses").FixValue(ctx, poses)
    sampler.ExecuteForcedEvents(ctx)
    return sampler, ctx


def test_prior_sampler_binds_each_phase_in_its_frames():
    _, clouds, poses = _scene()
    sampler, ctx = _bound(clouds, poses)
    ps = sampler.GetOutputPort("prior_set").Eval(ctx)
    assert ps.ready and len(ps.priors) == 2 and ps.priors[0].num_steps == 20
    P = clouds["container"]  # cloud frame: the centroid's x, y, the cloud's bottom (fitting.CLOUD_FRAME)
    np.testing.assert_allclose(ps.X_W_cloud["container"][:3, 3], [*P[:, :2].mean(0), np.quantile(P[:, 2], 0.02)])
    np.testing.assert_allclose(ps.X_W_body["bowl"], poses["bowl"].GetAsMatrix4())
    assert ps.priors[1].features.shape[0] == 1


def test_prior_sampler_fails_clearly_without_an_object():
    _, clouds, poses = _scene()
    del clouds["bowl"]
    with pytest.raises(RuntimeError, match="no object 'bowl'"):
        _bound(clouds, poses)


def _run_steering(dut, sampler, sctx, table, clouds):
    """Fixes the Steering system's inputs (bound priors, clouds, the arm at home), runs it; its context."""
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("prior_set").FixValue(ctx, sampler.GetOutputPort("prior_set").Eval(sctx))
    pc = PointCloud(len(table))
    pc.mutable_xyzs()[:] = table.T.astype(np.float32)
    dut.GetInputPort("scene_cloud").FixValue(ctx, pc)
    dut.GetInputPort("object_clouds").FixValue(ctx, clouds)
    dut.GetInputPort("arm.state_estimated").FixValue(ctx, np.concatenate([[0, -0.785, 0, -2.356, 0, 1.571, 0.785],
                                                                          np.zeros(7)]))
    dut.ExecuteForcedEvents(ctx)
    return ctx


@pytest.mark.parametrize("method", ["steering", "rejection"])
def test_steering_composes_and_requests_phases(method):
    table, clouds, poses = _scene()
    sampler, sctx = _bound(clouds, poses)
    params = SteeringSystemParams(compose=ComposeParams(method=method, steering=SteeringParams(num_particles=4, seed=1)))
    dut = Steering(params, releases={"pour": False})
    ctx = _run_steering(dut, sampler, sctx, table, clouds)
    summary = dut.GetOutputPort("composition").Eval(ctx)
    # One attempt of 4 particles x (20 steps + x_0); an infeasible composition is composed twice more
    # (ComposeParams.restarts: this tiny 4-particle problem never reaches the feasibility threshold), unless
    # the restarts' time budget stops them (a loaded machine: an attempt then takes over half the budget).
    attempts = summary["attempts"]
    assert summary["method"] == method and summary["num_assemblies"] == 4 * 21 * attempts
    assert attempts == 1 if summary["feasible"] else (attempts == 3 or summary["restarts_stopped_for_time"])
    assert set(summary["score_terms"]) >= {"ik", "collision", "joint_limit", "connection", "total"}
    names = [r.name for r in dut.GetOutputPort("plan_request").Eval(ctx)]
    assert names == ["reach_container", "grasp_container", "lift_container", "carry_container", "pour"]
    # The runners-up, for the optimiser to plan when the chosen one is refused: distinct compositions,
    # each a whole skeleton of requests; steering's by score, no better than the chosen one.
    alternatives = dut.GetOutputPort("plan_alternatives").Eval(ctx)
    assert 1 <= len(alternatives) <= params.compose.plan_candidates - 1
    assert all([r.name for r in a] == names for a in alternatives)
    assert len(summary["alternatives"]) == len(alternatives)
    if method == "steering":
        totals = [summary["score_terms"]["total"]] + [a["score_terms"]["total"] for a in summary["alternatives"]]
        assert totals == sorted(totals) and len(set(np.round(totals, 9))) == len(totals)
    planning = dut.GetOutputPort("planning_object_clouds").Eval(ctx)
    assert planning["container"][:, 2].min() > params.tool_bottom_margin


def test_steering_problem_is_its_inputs_composition_problem():
    """Steering.problem: what the composition event composes (benchmarks.bench_compose times it); None until
    the priors are bound."""
    table, clouds, poses = _scene()
    sampler, sctx = _bound(clouds, poses)
    dut = Steering(SteeringSystemParams(), releases={"pour": False})
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("prior_set").FixValue(ctx, PriorSet([], [], {}, {}))
    assert dut.problem(ctx) is None  # nothing bound
    ctx = _run_steering(dut, sampler, sctx, table, clouds)
    problem = dut.problem(ctx)
    assert [ph.name for ph in problem.phases] == ["grasp", "pour"] and set(problem.object_clouds) == set(clouds)
    assert dut.compose_params == SteeringSystemParams().compose  # what the event composes with
    assert np.allclose(problem.q_start, [0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    g = torch.Generator().manual_seed(0)
    x0s = [prior.sample_noise(3, g) for prior in problem.priors]
    s = problem.scorer(x0s)
    assert s.shape == (3,) and np.all(np.isfinite(s)) and np.all(s <= 0.0)
    # S checks the robot against itself with Drake's checker of the robot alone (the system's world) ...
    folded = np.array(problem.q_start, float)
    folded[5] = 0.0  # the fingers in panda_link5
    assert problem.self_free(np.stack([problem.q_start, folded])).tolist() == [True, False]
    assembly, scores = problem.evaluate(x0s)
    assert "self_collision" in scores.terms
    # The segments that carry a tool score the fingers where they close on it, as the trajectory optimiser does.
    from h2a_drake.planning.phases import held_finger_width

    tool = problem.phases[0].tool
    X = assembly.X_WE[0][:, -1]  # each particle's grasp
    widths = problem.held_widths(assembly)
    assert set(widths) == {tool} and widths[tool].shape == (3,)
    for m in range(3):
        P_E = (problem.object_clouds[tool] - X[m, :3, 3]) @ X[m, :3, :3]
        assert widths[tool][m] == pytest.approx(held_finger_width(P_E, 0.08, "panda"), abs=1e-12)
    # ... unless told not to.
    off = Steering(SteeringSystemParams(self_collision=False), releases={"pour": False})
    assert off._problem(*dut._inputs(ctx)).self_free is None

    # Γ backs each grasp off along its approach until the palm clears the tool (palm_clearance_shift): points put
    # 7 mm into particle 0's palm move its whole grasp segment back, rigidly, by the shift that function gives.
    import dataclasses as dc

    from h2a_drake.steering.compose import palm_clearance_shift

    X_Wc = problem.X_W_cloud[tool]
    no_backoff = dc.replace(problem, grasp=dc.replace(problem.grasp, palm_backoff=0.0))
    X = X_Wc @ no_backoff.segments(x0s)[0][0].X_rel[0, -1]  # particle 0's grasp in W
    rng = np.random.default_rng(1)
    palm = X[:3, 3] + (rng.uniform(-0.005, 0.005, (40, 3)) + [0.0, 0.0, -0.030]) @ X[:3, :3].T
    clouds_in_palm = {**problem.object_clouds, tool: np.vstack([problem.object_clouds[tool], palm])}
    on = dc.replace(problem, object_clouds=clouds_in_palm).segments(x0s)[0][0].X_rel
    before = dc.replace(no_backoff, object_clouds=clouds_in_palm).segments(x0s)[0][0].X_rel
    P_Ac = (clouds_in_palm[tool] - X_Wc[:3, 3]) @ X_Wc[:3, :3]
    shift = palm_clearance_shift(before[:, -1], P_Ac, problem.grasp)
    assert shift[0] >= 0.007 and np.allclose(on[..., :3, :3], before[..., :3, :3])
    assert np.allclose(on[..., :3, 3], before[..., :3, 3] - shift[:, None, None] * before[:, -1, None, :3, 2])


def test_candidate_order_is_best_first_then_distinct_runners_up():
    from h2a_drake.steering.compose import _candidate_order

    scores = np.array([-0.3, -0.1, -0.1, -np.inf, -0.2, -0.05])
    assert _candidate_order(scores, 5, None, 3) == [5, 1, 4]  # the duplicate -0.1 once, -inf never
    assert _candidate_order(scores, 5, None, 1) == [5]
    # rejection: the accepted samples in the order drawn come first
    accepted = np.array([True, False, False, False, True, True])
    assert _candidate_order(scores, 0, accepted, 3) == [0, 4, 5]


def test_release_backs_off_along_the_approach_or_straight_up_where_that_folds_the_arm():
    dut = Steering(SteeringSystemParams())
    kin, world = dut._kin, dut._world
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])  # the hand down over the table
    back = dut._retreat(q)
    X0, X1 = kin.tcp_pose(np.stack([q, back[-1]]))
    assert np.allclose(X1[:3, 3] - X0[:3, 3], X0[:3, :3] @ [0, 0, -0.08] + [0, 0, 0.03], atol=2e-3)
    # A wrist whose back-off along the approach turns panda_rightfinger into panda_link5: straight up instead.
    q = np.array([-2.476, -1.7, 0.463, -2.498, 2.756, 0.388, -0.278])
    naive = dut._cartesian(q, np.array([0.0, 0.0, -0.08]), np.array([0.0, 0.0, 0.03]))
    assert world.collision_free(q) and not np.all(world.collision_free(naive))
    up = dut._retreat(q)
    assert np.all(world.collision_free(up))
    X0, X1 = kin.tcp_pose(np.stack([q, up[-1]]))
    assert np.allclose(X1[:3, 3] - X0[:3, 3], [0, 0, 0.11], atol=2e-3)


def test_carry_moves_the_tcp_straight_and_upright():
    dut = Steering(SteeringSystemParams())
    kin = dut._kin
    q_from = np.array([0.5, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785 + 0.5])
    q_to = np.array([-0.5, 0.3, 0.0, -1.9, 0.0, 2.2, 0.785 - 0.5])
    Q = dut._carry(q_from, q_to)
    assert Q is not None and np.allclose(Q[0], q_from) and np.allclose(Q[-1], q_to)
    X = kin.tcp_pose(Q)
    X0, X1 = X[0], X[-1]
    # the approach axis keeps its tilt from vertical within the ends' (the held object stays upright) ...
    tilt = np.degrees(np.arccos(np.clip(-X[:, 2, 2], -1, 1)))
    assert tilt.max() <= max(tilt[0], tilt[-1]) + 3.0
    # ... and the TCP rises by the arc in the middle of a straight line in xy
    mid = X[len(X) // 2, :3, 3]
    line = 0.5 * (X0[:3, 3] + X1[:3, 3])
    assert np.linalg.norm(mid[:2] - line[:2]) < 0.03 and mid[2] > line[2] + 0.03
    # an end on another IK branch is refused (the fallback is then a free-space motion)
    assert dut._carry(q_from, q_to + np.array([0, 0, 2.5, 0, -2.5, 0, 0])) is None


def test_steering_draws_its_particles_in_meshcat():
    from pydrake.geometry import Meshcat

    table, clouds, poses = _scene()
    sampler, sctx = _bound(clouds, poses)
    meshcat = Meshcat()
    params = SteeringSystemParams(compose=ComposeParams(steering=SteeringParams(num_particles=4, seed=1),
                                                        restarts=0))
    dut = Steering(params, releases={"pour": False}, meshcat=meshcat)
    ctx = _run_steering(dut, sampler, sctx, table, clouds)
    # one drawn step per scoring: T = 20 reverse steps plus the final x_0
    assert len(dut.particle_paths) == 21 and all(meshcat.HasPath(p) for p in dut.particle_paths)
    assert meshcat.HasPath("/h2a/clouds/scene")
