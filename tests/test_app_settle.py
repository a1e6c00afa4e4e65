"""The app judges a trial once the scene has come to rest (or a timeout), not while a mug still swings, and says
why a trial failed."""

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


def test_a_tool_lost_at_a_look_is_the_failure_reason_and_the_verdict_is_kept():
    from h2a_drake.app import execution_failure

    lost = [{"tool": "bowl", "corrected": False, "lost": True,
             "reason": "the bowl left the hand before carry_bowl: it is not in the hand: ..."}]
    failed = Outcome(False, "bowl_not_on_plate: the bowl touches the table")
    f = execution_failure(failed, lost, "the bowl last touched the robot at 5.80 s (in close_hand)")
    assert f["stage"] == "execution" and f["reason"].startswith("tool_lost: the bowl left the hand")
    assert f["outcome"] == failed.reason and "5.80 s" in f["last_touched"]
    # A look that measured (or did not) is not a loss: the scene's verdict is the reason.
    measured = [{"tool": "bowl", "corrected": True, "reason": "ok"}]
    assert execution_failure(failed, measured, None) == {"stage": "execution", "reason": failed.reason}
    assert execution_failure(Outcome(True, "ok"), lost, None) is None
