"""Hang prior against the truth: ``python -m benchmarks.bench_hang_prior [--priors DIR] [--names S1,S2,OOD]
[--seeds 100-102] [--no-aperture]``.

For each HangMugTree trial, the app's own perception, prior sampler and steering run on the station's
cameras (no execution). Each of steering's final particles is then read against the simulator's ground
truth: the mug's body pose where the hang segment ends (the particle's X_BA(H) in the observed cloud frames,
times the mug's true body pose in its observed cloud frame) and the task's own success geometry
(:func:`h2a_drake.tasks.hang_mug_tree.branch_threading`). Printed per trial: the share of final particles
whose handle a branch threads, their ring distance and arc length along the branch (the demos rest the
branch 1.7 cm from the ring's centre, 55–70 % out along it), the same for the chosen composition, and the
share that the aperture term of S passes. The ground truth is used to measure only.

``--no-aperture`` runs steering without the aperture term (no phase carries an aperture), to measure what it
adds.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
from pathlib import Path

import numpy as np

from h2a_drake.commands._common import parse_seeds
from h2a_drake.paths import REPO_ROOT


def hang_particles(scenario_file: Path, name: str, seed: int, priors: Path, aperture: bool = True) -> dict:
    """Final particles and the chosen composition of one trial, against the ground truth."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    import h2a_drake.steering.compose as compose
    from h2a_drake.app import AppConfig, MakeAppDiagram, config_for_robot, load_priors
    from h2a_drake.assets.objects import object_info
    from h2a_drake.config import load_scenario
    from h2a_drake.station import MakeStation
    from h2a_drake.tasks.hang_mug_tree import branch_threading

    sc = load_scenario(scenario_file, name)
    config = config_for_robot(AppConfig(priors_dir=priors), sc)
    phases, priors_ = load_priors(config, sc)
    if not aperture:
        phases = [dc.replace(ph, aperture=None) for ph in phases]
    config = dc.replace(config, seed=seed)
    station = MakeStation(sc, seed)
    diagram, systems = MakeAppDiagram(station, sc, config, phases, priors_)
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    sim.Initialize()
    plant = station.GetSubsystemByName("plant")
    pc = plant.GetMyContextFromRoot(root)

    def body(n):
        return plant.GetBodyByName("body", plant.GetModelInstanceByName(n))

    X_WM0 = plant.EvalBodyPoseInWorld(pc, body("mug")).GetAsMatrix4()
    X_WT = plant.EvalBodyPoseInWorld(pc, body("tree"))
    mug, tree = object_info(sc.object("mug").model), object_info(sc.object("tree").model)

    last = {}
    evaluate = compose.CompositionProblem.evaluate

    def spy(self, x0s):  # keep the last scoring of all M particles: steering's final ones
        assembly, scores = evaluate(self, x0s)
        if assembly.num_particles >= last.get("M", 2):
            last["assembly"], last["scores"], last["M"] = assembly, scores, assembly.num_particles
        return assembly, scores

    compose.CompositionProblem.evaluate = spy
    try:
        for n in ("perception", "prior_sampler", "steering"):
            s = systems[n]
            s.ExecuteForcedEvents(s.GetMyMutableContextFromRoot(root))
    finally:
        compose.CompositionProblem.evaluate = evaluate
    ps = systems["prior_sampler"]
    pset = ps.GetOutputPort("prior_set").Eval(ps.GetMyContextFromRoot(root))
    X_W_cloud = {k: np.asarray(v) for k, v in pset.X_W_cloud.items()}
    X_AM = np.linalg.inv(X_W_cloud["mug"]) @ X_WM0  # the mug's true body in its observed cloud frame

    def judge(X_BA_end):
        X_WM = X_W_cloud["tree"] @ X_BA_end @ X_AM
        th = [branch_threading(RigidTransform(X_WM), X_WT, mug, tree, i) for i in range(len(tree.branches))]
        t = min(th, key=lambda t: (not t.threaded, t.ring_distance))
        return t.threaded, t.ring_distance, t.s

    seg = next(g for g in last["assembly"].segments if g.kind == "object_object")
    truth = np.array([judge(X) for X in seg.X_rel[:, -1]], float)
    st = systems["steering"]
    comp = st.GetOutputPort("composition").Eval(st.GetMyContextFromRoot(root))
    chosen_phase = next(p for p in comp["phases"] if p["kind"] == "object_object")
    chosen = judge(np.asarray(chosen_phase["X_rel"])[-1])
    ap = np.asarray(last["scores"].terms.get("aperture", np.full(len(truth), np.nan)), float)
    return {"threaded": truth[:, 0], "ring": truth[:, 1], "s": truth[:, 2], "aperture": ap, "chosen": chosen,
            "terms": comp["score_terms"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--priors", type=Path, default=REPO_ROOT / "models" / "priors")
    ap.add_argument("--scenarios", type=Path, default=REPO_ROOT / "diagrams" / "hang_mug_tree.scenarios.yaml")
    ap.add_argument("--names", default="S1,S2,OOD")
    ap.add_argument("--seeds", default="100-102")
    ap.add_argument("--no-aperture", action="store_true", help="steer without the aperture term")
    args = ap.parse_args(argv)
    rows = []
    for name in args.names.split(","):
        for seed in parse_seeds(args.seeds):
            r = hang_particles(args.scenarios, name, seed, args.priors, aperture=not args.no_aperture)
            th, ring, s = r["threaded"], r["ring"], r["s"]
            c = r["chosen"]
            passed = np.nanmean(r["aperture"] < 0.5) if np.isfinite(r["aperture"]).any() else float("nan")
            print(f"{name} seed {seed}: threaded {th.mean():.2f} of {len(th)} final particles, ring "
                  f"{np.median(ring) * 100:.1f} cm, s {np.median(s) * 100:.1f} cm; aperture passes {passed:.2f} | "
                  f"chosen: threaded {bool(c[0])}, ring {c[1] * 100:.1f} cm, s {c[2] * 100:.1f} cm", flush=True)
            rows.append((th.mean(), bool(c[0])))
    rows = np.array(rows, float)
    print(f"mean share threaded {rows[:, 0].mean():.2f}; chosen threaded {int(rows[:, 1].sum())} of {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
