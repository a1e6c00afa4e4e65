"""The execution's HoldMonitor: which grasped objects touch the robot, when, in which Executor segment; and
advance_until_judged calls a monitor on its way without changing where the simulation stops."""

import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import ConstantVectorSource

from h2a_drake.app import advance_until_judged
from h2a_drake.config import load_scenario
from h2a_drake.execution.monitor import HoldMonitor
from h2a_drake.paths import DIAGRAMS_DIR
from h2a_drake.tasks.base import Outcome


@pytest.fixture(scope="module")
def hang_station():
    from h2a_drake.station import MakeStation

    scenario = load_scenario(DIAGRAMS_DIR / "hang_mug_tree.scenarios.yaml", "S1")
    station = MakeStation(scenario, seed=0)
    return scenario, station, station.GetSubsystemByName("plant")


def test_the_monitor_says_where_the_mug_last_touched_the_robot(hang_station):
    _, station, plant = hang_station
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    mug = plant.GetBodyByName("body", plant.GetModelInstanceByName("mug"))
    X_start = mug.EvalPoseInWorld(pc)
    between_fingers = plant.GetBodyByName("panda_hand_tcp").EvalPoseInWorld(pc).translation()
    monitor = HoldMonitor(plant, ["mug", "mug", "no_such_object"])
    assert monitor.objects == ["mug"]
    assert monitor.sample(pc, 0.0, "reach_mug") == frozenset()  # on the table, the hand far above it
    plant.SetFreeBodyPose(pc, mug, RigidTransform(between_fingers - [0.0, 0.0, 0.05]))
    assert monitor.sample(pc, 0.1, "lift_mug") == {"mug"}
    assert monitor.sample(pc, 0.2, "carry_mug") == {"mug"}
    plant.SetFreeBodyPose(pc, mug, X_start)
    monitor.sample(pc, 0.3, "hang")
    s = monitor.summary()["mug"]
    assert s["first_touch"] == {"t": 0.1, "segment": "lift_mug"}
    assert s["last_touch"] == {"t": 0.2, "segment": "carry_mug"} and s["left"] == {"t": 0.3, "segment": "hang"}
    assert s["touched_s"] == pytest.approx(0.2)
    assert monitor.describe() == "the mug last touched the robot at 0.20 s (in carry_mug)"


def test_a_monitor_is_called_every_period_and_the_simulation_stops_where_it_did():
    sim = Simulator(ConstantVectorSource([0.0]))
    sim.Initialize()
    seen = []
    out = advance_until_judged(sim, lambda: Outcome(True, "ok"), t_end=1.0, rest_timeout_s=0.0,
                               monitor=seen.append, monitor_period_s=0.3)
    assert out.success and seen == pytest.approx([0.3, 0.6, 0.9, 1.0])
    assert sim.get_context().get_time() == pytest.approx(1.0)
