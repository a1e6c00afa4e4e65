"""`h2a run` / `h2a eval` bad input, and the evaluation report."""

import argparse
import json
import shutil

import pytest

from h2a_drake.cli import main
from h2a_drake.evaluation import failure_table, success_table, throughput, write_report
from h2a_drake.paths import DIAGRAMS_DIR

POUR = str(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml")


def test_run_missing_prior_is_one_clear_line(tmp_path, capsys):
    rc = main(["run", POUR, "--name", "S1", "--priors", str(tmp_path), "--json", str(tmp_path / "out.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "missing prior checkpoint" in err[0]
    assert not (tmp_path / "out.json").exists()


def test_run_unknown_scenario_name(capsys):
    assert main(["run", POUR, "--name", "S7"]) == 2
    assert "unknown scenario name 'S7'" in capsys.readouterr().err


def test_run_prior_for_another_hand(tmp_path, capsys):
    import torch

    from h2a_drake.priors.checkpoint import save_prior
    from h2a_drake.priors.model import PriorConfig, TrajectoryPrior

    torch.manual_seed(0)
    ao = TrajectoryPrior(PriorConfig(kind="agent_object", hand="wide"))
    oo = TrajectoryPrior(PriorConfig(kind="object_object"))
    meta = dict(data_hash="0", data_label="test", step=0, heldout_loss=None, command="test")
    (tmp_path / "panda_agent_object").mkdir()
    (tmp_path / "pour_in_bowl_pour").mkdir()
    save_prior(tmp_path / "panda_agent_object" / "prior", ao, **meta)
    save_prior(tmp_path / "pour_in_bowl_pour" / "prior", oo, **meta)
    rc = main(["run", POUR, "--name", "S1", "--priors", str(tmp_path)])
    assert rc == 2 and "trained for hand 'wide', not 'panda'" in capsys.readouterr().err


def _trial(task, variant, method, seed, success):
    return {"task": task, "variant": variant, "method": method, "seed": seed, "success": success,
            "planning_wall_time_s": 10.0, "sim_time_s": 20.0}


def test_success_table_and_throughput(tmp_path):
    results = [_trial("pour_in_bowl", v, m, s, (s + (m == "steering")) % 2 == 0 or m == "steering")
               for v in ("S1", "S2", "OOD") for m in ("steering", "rejection") for s in range(4)]
    table = success_table(results)
    lines = table.strip().splitlines()
    assert lines[0].startswith("| method | PourInBowl S1 | PourInBowl S2 | PourInBowl OOD | ID avg | OOD avg |")
    assert lines[2].startswith("| steering | 1.00 (4/4)") and "0.50 (2/4)" in lines[3]
    tp = throughput(results)
    assert tp["steering"] == pytest.approx(12 / (12 * 30 / 3600)) and tp["rejection"] < tp["steering"]
    failed = next(r for r in results if not r["success"])
    failed["failure_reason"] = {"stage": "execution", "reason": "spilled: 3/20 spheres in the bowl (need 80%)",
                                "last_touched": "the cup last touched the robot at 9.10 s (in open_hand)"}
    paths = write_report(results, tmp_path / "eval")
    assert json.loads(paths["trials"].read_text())["trials"][0]["task"] == "pour_in_bowl"
    text = paths["table"].read_text()
    assert text.startswith("| method | PourInBowl S1") and "| steering | 1.00 (4/4)" in text
    assert "## Failures" in text
    rows = [x for x in text.split("## Failures")[1].splitlines() if x.startswith("| PourInBowl")]
    assert len(rows) == sum(not r["success"] for r in results)  # one row per failed trial
    assert "| execution | spilled: 3/20 spheres in the bowl (need 80%) | the cup last touched the robot at 9.10 s" \
        in text
    assert failure_table([r for r in results if r["success"]]) == ""
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG"


def test_eval_unknown_method_and_grasp_dataset_without_data(tmp_path, capsys):
    assert main(["eval", "--scenarios", POUR, "--names", "S1", "--seeds", "0", "--methods", "magic",
                 "--out", str(tmp_path / "ev")]) == 2
    assert "unknown method 'magic'" in capsys.readouterr().err
    assert not (tmp_path / "ev").exists()
    assert main(["grasp-dataset", str(tmp_path), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no D_ro files" in err[0]
    assert not (tmp_path / "ds").exists()


def test_make_demos_refuses_a_negative_layout_offset(tmp_path, capsys):
    assert main(["make-demos", "--task", "pour_in_bowl", "--variants", "S1", "--n", "1", "--layout-offset", "-1",
                 "--out", str(tmp_path / "demos")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--layout-offset must be >= 0" in err[0]
    assert not (tmp_path / "demos").exists()


@pytest.mark.parametrize("command", ["run", "scene", "eval"])
def test_simulating_commands_refuse_a_hardware_scenario(command, capsys, tmp_path):
    hw = str(DIAGRAMS_DIR / "hardware_franka.scenarios.yaml")
    argv = {"run": ["run", hw, "--name", "pour_in_bowl_S1"], "scene": ["scene", hw, "--name", "pour_in_bowl_S1"],
            "eval": ["eval", "--scenarios", hw, "--names", "pour_in_bowl_S1", "--seeds", "0", "--out",
                     str(tmp_path / "e")]}[command]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "!Hardware backend" in err[0]
    assert not (tmp_path / "e").exists()


@pytest.mark.slow
def test_demo_runs_the_whole_diagram_and_writes_a_replay(tmp_path, capsys):
    html = tmp_path / "demo.html"
    rc = main(["demo", "--html", str(html)])
    out = capsys.readouterr().out
    result = json.loads(out[out.index("{\n"): out.rindex("}") + 1])  # after the Meshcat URL line
    assert result["task"] == "pour_in_bowl" and result["variant"] == "S1" and result["method"] == "steering"
    assert rc == (0 if result["success"] else 1)
    # it planned every phase and executed them (a failure would name its stage; never a bare "failed")
    assert result["num_assemblies"] == 64 * 21 and result["sim_time_s"] > 5.0
    assert result["success"] or result["failure_reason"]["stage"] == "execution"
    # PourInBowl names no in-hand look (Task.in_hand_looks): the plan executes as planned.
    assert result["in_hand_corrections"] == []
    assert html.stat().st_size > 100_000 and "<html" in html.read_text()[:2000].lower()


def test_app_perceives_a_fixed_object_that_a_phase_acts_on():
    from h2a_drake.app import AppConfig, MakeAppDiagram, load_priors
    from h2a_drake.config import load_scenario
    from h2a_drake.station import MakeStation

    scenario = load_scenario(DIAGRAMS_DIR / "hang_mug_tree.scenarios.yaml", "OOD")  # a welded tree and kettle
    phases, priors = load_priors(AppConfig(), scenario)
    _, systems = MakeAppDiagram(MakeStation(scenario, 0), scenario, AppConfig(), phases, priors)
    names = [name for name, _ in systems["perception"]._params.objects]
    assert "mug" in names and "tree" in names  # the hang target, though fixed
    assert "kettle" not in names  # fixed context stays part of the scene cloud


def _fake_trial(calls):
    def run(job):
        file, name, seed, method = job[:4]
        calls.append((name, seed, method))
        return {"task": "pour_in_bowl", "variant": name, "seed": seed, "method": method, "success": seed % 2 == 0,
                "failure_reason": None, "planning_wall_time_s": 1.0, "num_assemblies": 8, "sim_time_s": 1.0,
                "file": str(file)}
    return run


def test_eval_keeps_finished_trials_and_resumes(tmp_path, monkeypatch):
    import h2a_drake.commands.run as run_cmd

    out = tmp_path / "eval"
    out.mkdir()
    done = _fake_trial([])(("diagrams/pour_in_bowl.scenarios.yaml", "S1", 0, "rejection"))
    (out / "trials.partial.jsonl").write_text(json.dumps(done) + "\n" + '{"task": "pour_in_bo')  # cut short
    calls = []
    monkeypatch.setattr(run_cmd, "_eval_one", _fake_trial(calls))
    args = ["eval", "--scenarios", POUR, "--names", "S1", "--seeds", "0-2", "--methods", "rejection", "--jobs", "1",
            "--out", str(out)]
    assert main(args + ["--resume"]) == 0
    assert calls == [("S1", 1, "rejection"), ("S1", 2, "rejection")]  # seed 0 was kept
    trials = json.loads((out / "trials.json").read_text())["trials"]
    assert [t["seed"] for t in trials] == [0, 1, 2]
    assert not (out / "trials.partial.jsonl").exists()
    calls.clear()
    assert main(args) == 0  # without --resume every trial runs again
    assert len(calls) == 3


def test_open_loop_reaches_every_trial(tmp_path, monkeypatch):
    import h2a_drake.commands.run as run_cmd

    jobs = []
    fake = _fake_trial([])
    monkeypatch.setattr(run_cmd, "_eval_one", lambda job: (jobs.append(job), fake(job))[1])
    args = ["eval", "--scenarios", POUR, "--names", "S1", "--seeds", "0-1", "--methods", "rejection", "--jobs", "1"]
    assert main(args + ["--out", str(tmp_path / "closed")]) == 0
    assert main(args + ["--out", str(tmp_path / "open"), "--open-loop"]) == 0
    assert [j[6] for j in jobs] == [True, True, False, False]  # the job's in-hand correction flag
    assert run_cmd._config(argparse.Namespace(particles=8, priors=None, open_loop=True), "steering") \
        .in_hand_correction is False


def test_an_unexpected_trial_error_is_recorded_not_raised(monkeypatch):
    import h2a_drake.app
    from h2a_drake.commands.run import _eval_one

    def broken(*a, **k):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(h2a_drake.app, "run_trial", broken)
    r = _eval_one((POUR, "S1", 0, "rejection", 8, None, True))
    assert r["success"] is False and r["failure_reason"]["stage"] == "error"
    assert r["failure_reason"]["reason"].startswith("ZeroDivisionError: division by zero")
