"""The hardware station and the sim robot: the Hardware backend loads, the station exports the sim station's
non-``sim.`` ports, the sim robot answers only through LCM, and PourInBowl S1 runs to success through LCM.

Every LCM here is ``memq://`` in this process: the fixture ``memq_only`` (tests/conftest.py) fails any test that opens another.
"""

import dataclasses as dc
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from h2a_drake import ports
from h2a_drake.config import Hardware, Sim, dump_scenario, load_scenario
from h2a_drake.errors import H2AError
from h2a_drake.paths import DIAGRAMS_DIR

HW_FILE = DIAGRAMS_DIR / "hardware_franka.scenarios.yaml"
HW_NAME = "pour_in_bowl_S1"


# Every LCM these tests open is in-process (tests/conftest.py: memq_only).
pytestmark = pytest.mark.usefixtures("memq_only")


@pytest.fixture(scope="module")
def hw_scenario():
    return load_scenario(HW_FILE, HW_NAME)


def _constant_controller(station, q, width):
    b = DiagramBuilder()
    b.AddSystem(station)
    arm = b.AddSystem(ConstantVectorSource(np.asarray(q, float)))
    hand = b.AddSystem(ConstantVectorSource([float(width)]))
    b.Connect(arm.get_output_port(), station.GetInputPort(ports.ARM_POSITION))
    b.Connect(hand.get_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    return b.Build()


def _both_ends(scenario, q, width, *, camera_period_s=0.0, seed=0):
    """(robot simulator, controller simulator, hardware station, sim robot), initialised, over one memq LCM."""
    from h2a_drake.hardware.lcm_bus import in_process_lcm
    from h2a_drake.hardware.sim_robot import MakeSimRobot
    from h2a_drake.hardware.station import initialize_or_explain
    from h2a_drake.station import MakeStation

    if camera_period_s == 0.0:
        scenario = dc.replace(scenario, backend=dc.replace(scenario.backend, camera_wait_s=0.0))
    lcm = in_process_lcm("test")
    robot = MakeSimRobot(scenario, seed, lcm=lcm, camera_period_s=camera_period_s)
    station = MakeStation(scenario, seed, lcm=lcm)
    controller = _constant_controller(station, q, width)
    robot_sim, controller_sim = Simulator(robot), Simulator(controller)
    robot_sim.Initialize()
    initialize_or_explain(controller_sim, station)
    return robot_sim, controller_sim, station, robot


# ---- the scenario file ----------------------------------------------------------------------------------
def test_hardware_scenario_loads_round_trips_and_mirrors_pour_s1(hw_scenario, pour_s1):
    from pydrake.common.yaml import yaml_load_typed

    from h2a_drake.config import Scenario

    assert isinstance(hw_scenario.backend, Hardware) and isinstance(pour_s1.backend, Sim)
    hw = hw_scenario.backend
    assert (hw.arm_command_channel, hw.arm_status_channel) == ("PANDA_COMMAND", "PANDA_STATUS")
    assert [c.name for c in hw.cameras] == [c.name for c in hw_scenario.cameras]
    text = dump_scenario(hw_scenario)
    assert "backend: !Hardware" in text
    assert dump_scenario(yaml_load_typed(schema=Scenario, data=text)) == text
    # What the sim robot simulates is PourInBowl S1.
    for field in ("objects", "robot", "cameras", "plant_config", "table_size", "table_center_xy"):
        assert dump_scenario(dc.replace(pour_s1, **{field: getattr(hw_scenario, field)})) == dump_scenario(pour_s1), field
    for field in ("num_particles", "particle_radius", "particle_mass", "success_fraction"):
        assert getattr(hw_scenario.task_params, field) == getattr(pour_s1.task_params, field)


def test_backend_tags_and_bad_values_give_one_clear_line(tmp_path, hw_scenario):
    from h2a_drake.station import MakeStation

    f = tmp_path / "b.scenarios.yaml"
    f.write_text("S1:\n  task: pour_in_bowl\n  objects: [{name: container, model: cup}, {name: bowl, model: bowl}]\n"
                 "  backend: !Sim {}\n")
    assert isinstance(load_scenario(f, "S1").backend, Sim)
    f.write_text(f.read_text().replace("!Sim {}", "!Robot {}"))
    with pytest.raises(H2AError, match="cannot read scenario 'S1'.*Robot"):
        load_scenario(f, "S1")
    bad = [dict(workspace_min=[1.0, -0.6, 0.01]), dict(status_timeout_s=0.0), dict(arm_command_channel=""),
           dict(cameras=[dc.replace(hw_scenario.backend.cameras[0], source="kinect")]),
           dict(velocity_limit_scale=1.5), dict(cameras=hw_scenario.backend.cameras[:2])]
    for change in bad:
        scenario = dc.replace(hw_scenario, backend=dc.replace(hw_scenario.backend, **change))
        with pytest.raises(H2AError, match="backend|camera"):
            MakeStation(scenario)
    from h2a_drake.hardware.sim_robot import MakeSimRobot

    with pytest.raises(H2AError, match="has no Hardware backend"):
        MakeSimRobot(dc.replace(hw_scenario, backend=Sim()))


def test_lcm_urls_are_checked_and_tests_cannot_reach_a_network():
    from h2a_drake.hardware.lcm_bus import make_lcm

    with pytest.raises(H2AError, match="bad LCM URL"):
        make_lcm("239.255.76.67:7667")
    with pytest.raises(AssertionError, match="non-memq"):  # the fixture above, before any socket opens
        make_lcm("udpm://239.255.76.67:7667?ttl=0")


# ---- the station ----------------------------------------------------------------------------------------
def test_port_maps_equal_the_sim_stations_less_sim_ports(hw_scenario):
    from h2a_drake.hardware.lcm_bus import in_process_lcm
    from h2a_drake.station import MakeStation

    sim_station = MakeStation(dc.replace(hw_scenario, backend=Sim()), seed=0)
    hw_station = MakeStation(hw_scenario, seed=0, lcm=in_process_lcm())
    sim_in, sim_out = ports.port_map(sim_station)
    hw_in, hw_out = ports.port_map(hw_station)
    assert hw_in == sim_in
    assert hw_out == {p for p in sim_out if not p.startswith("sim.")}
    assert (hw_in, hw_out) == ports.expected_ports(hw_station.info.camera_names, sim=False)
    assert hw_station.info.camera_names == sim_station.info.camera_names
    # Same port kinds and types, so that the app connects to either.
    sim_ctx, hw_ctx = sim_station.CreateDefaultContext(), hw_station.CreateDefaultContext()
    for name in hw_out:
        a, b = sim_station.GetOutputPort(name), hw_station.GetOutputPort(name)
        assert a.get_data_type() == b.get_data_type() and a.size() == b.size(), name
        assert type(a.Allocate().get_value()) is type(b.Allocate().get_value()), name
    for name in hw_in:
        a, b = sim_station.GetInputPort(name), hw_station.GetInputPort(name)
        assert a.get_data_type() == b.get_data_type() and a.size() == b.size(), name
    # The calibration in the file is what the sim robot renders with.
    for cam in hw_station.info.camera_names:
        X_sim = sim_station.GetOutputPort(f"{cam}.X_WC").Eval(sim_ctx).GetAsMatrix4()
        X_hw = hw_station.GetOutputPort(f"{cam}.X_WC").Eval(hw_ctx).GetAsMatrix4()
        np.testing.assert_allclose(X_hw, X_sim, atol=1e-6)
        k_sim = sim_station.GetOutputPort(f"{cam}.intrinsics").Eval(sim_ctx)
        k_hw = hw_station.GetOutputPort(f"{cam}.intrinsics").Eval(hw_ctx)
        np.testing.assert_allclose(k_hw.intrinsic_matrix(), k_sim.intrinsic_matrix(), atol=1e-9)
        assert (k_hw.width(), k_hw.height()) == (k_sim.width(), k_sim.height())


def test_without_a_robot_initialisation_fails_clearly_and_sends_nothing(hw_scenario):
    from h2a_drake.hardware.lcm_bus import in_process_lcm
    from h2a_drake.hardware.station import initialize_or_explain
    from h2a_drake.station import MakeStation

    lcm = in_process_lcm()
    sent = []
    for channel in ("PANDA_COMMAND", "PANDA_HAND_COMMAND"):
        lcm.Subscribe(channel, lambda data, c=channel: sent.append(c))
    quick = dc.replace(hw_scenario.backend, status_wait_s=0.05, camera_wait_s=0.0)
    station = MakeStation(dc.replace(hw_scenario, backend=quick), lcm=lcm)
    simulator = Simulator(_constant_controller(station, hw_scenario.robot.q0, 0.08))
    t0 = time.perf_counter()
    with pytest.raises(H2AError, match="no answer from the robot.*PANDA_STATUS"):
        initialize_or_explain(simulator, station)
    assert time.perf_counter() - t0 < 2.0
    while lcm.HandleSubscriptions(0) > 0:
        pass
    assert sent == []


def test_sim_robot_answers_through_lcm_only(hw_scenario):
    """Status at initialisation, commands followed (arm and a squeezing hand), images as rendered."""
    from drake import lcmt_schunk_wsg_command

    q0 = np.asarray(hw_scenario.robot.q0)
    q_cmd = q0 + np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.2])
    robot_sim, controller_sim, station, robot = _both_ends(hw_scenario, q_cmd, -0.02, camera_period_s=0.1)
    hand_msgs = []
    station.hardware.lcm.Subscribe("PANDA_HAND_COMMAND",
                                   lambda d: hand_msgs.append(lcmt_schunk_wsg_command.decode(d)))
    ctx = station.GetMyContextFromRoot(controller_sim.get_context())
    # At initialisation the controller already sees the robot as measured (it waited for the status).
    np.testing.assert_allclose(station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(ctx), np.r_[q0, np.zeros(7)])
    np.testing.assert_allclose(station.GetOutputPort(ports.HAND_STATE).Eval(ctx), [0.08, 0.0])
    # ... and the images the sim robot rendered at t = 0, bit for bit (colour and depth).
    sim_station = robot.info.station
    sim_ctx = sim_station.GetMyContextFromRoot(robot_sim.get_context())
    for cam in station.info.camera_names:
        for signal in (ports.RGB_IMAGE, ports.DEPTH_IMAGE):
            got = np.asarray(station.GetOutputPort(f"{cam}.{signal}").Eval(ctx).data)
            want = np.asarray(sim_station.GetOutputPort(f"{cam}.{signal}").Eval(sim_ctx).data)
            np.testing.assert_array_equal(got, want, err_msg=f"{cam}.{signal}")
    # The controller diagram holds no simulation.
    names = {s.get_name() for s in controller_sim.get_system().GetSystems()}
    assert "plant" not in names and not any("scene_graph" in n for n in names)
    from h2a_drake.hardware.lcm_bus import advance_lockstep

    advance_lockstep([controller_sim, robot_sim], 0.8, 0.002)
    q = station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(ctx)[:7]
    np.testing.assert_allclose(q, q_cmd, atol=5e-3)
    # The squeeze arrives signed (the hand closes fully: nothing to grasp), with its grip force.
    assert abs(station.GetOutputPort(ports.HAND_STATE).Eval(ctx)[0]) < 3e-3
    assert hand_msgs and hand_msgs[-1].target_position_mm == pytest.approx(-20.0)
    assert hand_msgs[-1].force == pytest.approx(40.0)
    assert station.hardware.watchdog_status(controller_sim.get_context()).ok


def test_app_diagram_builds_on_the_hardware_station_and_sees_the_sim_robot(hw_scenario):
    """MakeAppDiagram on the hardware station: every port connects; perception's inputs are the sim robot's
    images and state; without a plan the executor holds the measured position and the arm stays put."""
    from h2a_drake.app import AppConfig, load_priors
    from h2a_drake.hardware.lcm_bus import advance_lockstep
    from h2a_drake.hardware.run import make_app_over_lcm
    from h2a_drake.hardware.station import initialize_or_explain

    config = AppConfig()
    phases, priors = load_priors(config, hw_scenario)
    robot, app, systems = make_app_over_lcm(hw_scenario, 0, config, phases, priors)
    assert app.num_input_ports() == 0  # nothing left unconnected at the top
    robot_sim, app_sim = Simulator(robot), Simulator(app)
    robot_sim.Initialize()
    initialize_or_explain(app_sim, systems["station"])
    root = app_sim.get_context()
    perception = systems["perception"]
    pctx = perception.GetMyContextFromRoot(root)
    sim_station = robot.info.station
    sctx = sim_station.GetMyContextFromRoot(robot_sim.get_context())
    for i in range(perception.num_input_ports()):
        port = perception.get_input_port(i)
        assert port.HasValue(pctx), port.get_name()
    for cam in systems["station"].info.camera_names:
        got = np.asarray(perception.GetInputPort(f"{cam}.depth_image").Eval(pctx).data)
        np.testing.assert_array_equal(got, np.asarray(sim_station.GetOutputPort(f"{cam}.depth_image").Eval(sctx).data))
    q0 = np.asarray(hw_scenario.robot.q0)
    np.testing.assert_allclose(perception.GetInputPort(ports.ARM_STATE_ESTIMATED).Eval(pctx)[:7], q0)
    advance_lockstep([app_sim, robot_sim], 0.1, 0.002)
    executor = systems["executor"]
    np.testing.assert_allclose(executor.GetOutputPort(ports.ARM_POSITION).Eval(executor.GetMyContextFromRoot(root)),
                               q0, atol=1e-9)
    np.testing.assert_allclose(sim_station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(sctx)[:7], q0, atol=1e-3)


# ---- the command line -----------------------------------------------------------------------------------
def test_cli_sim_robot_runs_and_refuses_bad_input(capsys):
    from h2a_drake.cli import main

    t0 = time.perf_counter()
    assert main(["sim-robot", str(HW_FILE), "--name", HW_NAME, "--lcm", "memq://cli", "--duration", "0.3",
                 "--no-cameras"]) == 0
    assert time.perf_counter() - t0 >= 0.3  # real time
    out = capsys.readouterr().out
    assert "PANDA_STATUS" in out and "stopped at t = 0.30" in out
    assert main(["sim-robot", str(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml"), "--name", "S1",
                 "--lcm", "memq://cli"]) == 2
    assert "has no Hardware backend" in capsys.readouterr().err
    assert main(["sim-robot", str(HW_FILE), "--name", HW_NAME, "--lcm", "bogus"]) == 2
    assert "bad LCM URL" in capsys.readouterr().err
    for command in ("hardware-privileged", "hardware-run"):
        assert main([command, str(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml"), "--name", "S1", "--in-process"]) == 2
        assert "has no Hardware backend" in capsys.readouterr().err


# ---- end to end -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_pour_s1_through_lcm_succeeds_and_matches_direct_simulation(hw_scenario):
    """The controller (hardware station + the privileged plan of seed 0) against the sim robot through LCM
    alone: success, and the final object poses of the direct simulation of the same seed within 1 cm / 2°."""
    from h2a_drake.hardware.run import object_poses, run_privileged_over_lcm
    from h2a_drake.planning.ik import make_planning_model
    from h2a_drake.solvers.motion_script import execute_script
    from h2a_drake.solvers.privileged import get_planner
    from h2a_drake.station import MakeStation
    from h2a_drake.tasks import get_task

    seed = 0
    scenario = dc.replace(hw_scenario, backend=Sim())
    station = MakeStation(scenario, seed)
    model = make_planning_model(scenario.robot.X_WBase.GetDeterministicValue())
    script = get_planner(scenario.task)(scenario, station.info.X_WO, model, np.asarray(scenario.robot.q0))
    simulator, _ = execute_script(station, script)
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    direct = get_task(scenario.task).check_success(plant, plant_context, scenario)
    direct_poses = object_poses(plant, plant_context, scenario)

    result = run_privileged_over_lcm(hw_scenario, seed)  # plans for itself, from its sim robot's layout
    assert direct.success, direct.reason
    assert result.success, result.reason
    assert result.details["in_bowl"] >= 0.8 * result.details["total"]
    assert result.watchdog["ok"] and result.limiter_counts["workspace_blocked"] == 0
    assert result.max_tracking_error_rad < 0.02 and result.max_status_age_s <= 0.0041
    for name, X in direct_poses.items():
        Y = result.final_poses[name]
        assert np.linalg.norm(X[:3, 3] - Y[:3, 3]) < 0.01, name
        angle = np.arccos(np.clip((np.trace(X[:3, :3].T @ Y[:3, :3]) - 1) / 2, -1, 1))
        assert np.degrees(angle) < 2.0, name


@pytest.mark.slow
def test_the_learned_app_pours_s1_through_lcm(hw_scenario):
    """The whole learned diagram (perception, shipped priors, steering, trajectory optimiser, executor) on the
    hardware station, against the sim robot through LCM alone: it pours, and the watchdog never held it."""
    from h2a_drake.app import AppConfig
    from h2a_drake.hardware.run import run_trial_over_lcm

    result = run_trial_over_lcm(hw_scenario, 0, AppConfig())
    assert result.success, result.failure_reason
    assert result.details["in_bowl"] >= 0.8 * result.details["total"]
    assert result.details["watchdog"] == "ok"
    assert result.composition["feasible"] and result.num_assemblies == 64 * 21
