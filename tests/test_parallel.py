"""Trial dispatch (h2a_drake.parallel): in process, over processes, and as Ray tasks on a loopback instance."""

from __future__ import annotations

import json
import math
import os

import pytest

from h2a_drake.cli import main
from h2a_drake.parallel import map_jobs


def test_in_process_and_over_processes_keep_the_jobs_order():
    jobs = [7, 3, 11, 0, 5]
    expect = [math.factorial(j) for j in jobs]
    assert map_jobs(math.factorial, jobs, workers=1, progress=False) == expect
    assert map_jobs(math.factorial, jobs, workers=2, progress=False) == expect


def test_ray_local_instance_on_loopback_keeps_the_jobs_order():
    ray = pytest.importorskip("ray")

    def square_where(j):  # defined here: Ray ships it by value (the tests folder is no package on workers)
        import os

        import ray

        return j * j, os.getpid(), {n["NodeManagerAddress"] for n in ray.nodes()}

    out = map_jobs(square_where, [4, 1, 3], workers=2, ray="local", progress=False)
    assert [o[0] for o in out] == [16, 1, 9]
    assert all(o[1] != os.getpid() for o in out)  # ran in Ray workers, not here
    # one node, this machine (Ray 2.60 reports the host's own address even when asked for 127.0.0.1)
    assert all(len(o[2]) == 1 and o[2] == out[0][2] for o in out)
    assert not ray.is_initialized()  # the instance started for the call is shut down


@pytest.mark.slow
def test_eval_runs_a_trial_as_a_ray_task(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "eval"
    main(["eval", "--scenarios", "diagrams/pour_in_bowl.scenarios.yaml", "--names", "S1", "--seeds", "0",
          "--methods", "rejection", "--particles", "8", "--out", str(out), "--ray", "local"])
    trials = json.loads((out / "trials.json").read_text())
    (t,) = trials if isinstance(trials, list) else trials["trials"]
    assert t["task"] == "pour_in_bowl" and t["variant"] == "S1" and t["method"] == "rejection"
    assert t["num_assemblies"] > 0 and t["planning_wall_time_s"] > 0
    assert (out / "table.md").is_file()


def test_on_result_hears_every_job_once_with_its_index():
    heard = []
    out = map_jobs(math.factorial, [5, 2, 4], workers=2, progress=False, on_result=lambda i, r: heard.append((i, r)))
    assert out == [120, 2, 24]
    assert sorted(heard) == [(0, 120), (1, 2), (2, 24)]


def _abort_on_3(j):
    if j == 3:
        os.abort()  # what a failed Drake assertion does to its process
    if j == 4:
        raise ValueError("four")
    return 2 * j


def test_isolated_jobs_survive_a_job_whose_process_dies():
    # PrepareTable OOD (session 4): a Drake C++ assertion aborted one trial's process, the process pool broke,
    # and `h2a eval` died with 7 trials to go and no table.
    out = map_jobs(_abort_on_3, [1, 3, 2, 5], workers=2, progress=False, isolate=True,
                   on_crash=lambda job, code: ("crashed", job, code))
    assert out[0] == 2 and out[2] == 4 and out[3] == 10
    assert out[1][:2] == ("crashed", 3) and out[1][2] == -6  # SIGABRT
    # An exception is the job's own error, raised here as before; a death without on_crash is one clear line.
    with pytest.raises(ValueError, match="four"):
        map_jobs(_abort_on_3, [1, 4], workers=2, progress=False, isolate=True)
    from h2a_drake.errors import H2AError

    with pytest.raises(H2AError, match=r"its process died, exit code -6 \(SIGABRT\)"):
        map_jobs(_abort_on_3, [3], workers=1, progress=False, isolate=True)


def test_eval_records_a_trial_whose_process_died():
    from h2a_drake.commands.run import _eval_crashed

    r = _eval_crashed(("diagrams/pour_in_bowl.scenarios.yaml", "S1", 0, "steering", 64, None), -6)
    assert r["task"] == "pour_in_bowl" and r["success"] is False
    assert r["failure_reason"] == {"stage": "error", "reason": "the trial's process died, exit code -6 (SIGABRT)"}
