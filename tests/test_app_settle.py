"""The app judges a trial once the scene has come to rest (or a timeout), not while a mug still swings."""

import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import ConstantVectorSource

from h2a_drake.app import advance_until_judged
from h2a_drake.tasks.base import Outcome


def _sim():
    sim = Simulator(ConstantVectorSource([0.0]))
    sim.Initialize()
    return sim


def _judge(sim, rests_at, then=Outcome(True, "ok")):
    calls = []

    def judge():
        t = sim.get_context().get_time()
        calls.append(t)
        return then if t >= rests_at else Outcome(False, f"still_moving: at {t:.1f} s")
    return judge, calls


def test_a_swinging_scene_is_judged_once_it_rests():
    sim = _sim()
    judge, calls = _judge(sim, rests_at=6.2)
    out = advance_until_judged(sim, judge, t_end=5.0, rest_timeout_s=6.0, poll_s=0.5)
    assert out.success and calls[0] == pytest.approx(5.0) and calls[-1] == pytest.approx(6.5)


def test_still_moving_at_the_timeout_is_the_verdict():
    sim = _sim()
    judge, calls = _judge(sim, rests_at=99.0)
    out = advance_until_judged(sim, judge, t_end=2.0, rest_timeout_s=1.2, poll_s=0.5)
    assert not out.success and out.reason.startswith("still_moving")
    assert calls == pytest.approx([2.0, 2.5, 3.0, 3.2]) and sim.get_context().get_time() == pytest.approx(3.2)


def test_other_verdicts_are_final_at_once():
    sim = _sim()
    judge, calls = _judge(sim, rests_at=0.0, then=Outcome(False, "fell_on_table: the mug lies on the table"))
    out = advance_until_judged(sim, judge, t_end=4.0, rest_timeout_s=6.0)
    assert out.reason.startswith("fell_on_table") and calls == pytest.approx([4.0])
