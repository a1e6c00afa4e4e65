"""Evaluation reports: every trial's JSON, the paper's Tab. 1 as Markdown, and a throughput plot."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from h2a_drake.io import atomic_path, write_json_atomic, write_text_atomic

TASK_TITLES = {"pour_in_bowl": "PourInBowl", "hang_mug_tree": "HangMugTree", "prepare_table": "PrepareTable"}


def success_table(results: list[dict]) -> str:
    """Markdown in the form of the paper's Tab. 1: per method, S1, S2 and OOD per task, ID and OOD averages."""
    rate = defaultdict(list)
    tasks, methods = [], []
    for r in results:
        rate[(r["method"], r["task"], r["variant"])].append(bool(r["success"]))
        if r["task"] not in tasks:
            tasks.append(r["task"])
        if r["method"] not in methods:
            methods.append(r["method"])
    variants = ["S1", "S2", "OOD"]
    head = "| method | " + " | ".join(f"{TASK_TITLES.get(t, t)} {v}" for t in tasks for v in variants) + " | ID avg | OOD avg |"
    sep = "|" + "---|" * (2 + len(tasks) * len(variants) + 1)
    lines = [head, sep]
    for m in methods:
        cells, ids, oods = [], [], []
        for t in tasks:
            for v in variants:
                xs = rate.get((m, t, v))
                if xs:
                    cells.append(f"{np.mean(xs):.2f} ({sum(xs)}/{len(xs)})")
                    (oods if v == "OOD" else ids).append(np.mean(xs))
                else:
                    cells.append("–")
        avg = lambda a: f"{np.mean(a):.2f}" if a else "–"  # noqa: E731
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {avg(ids)} | {avg(oods)} |")
    return "\n".join(lines) + "\n"


def failure_table(results: list[dict]) -> str:
    """Markdown: every failed trial, with the stage that failed, its reason, and (execution failures) where the
    robot last touched the grasped object (see :class:`~h2a_drake.execution.monitor.HoldMonitor`). Empty when
    every trial succeeded."""
    failed = [r for r in results if not r["success"]]
    if not failed:
        return ""

    def cell(text) -> str:
        text = str(text or "").replace("|", "/").replace("\n", " ")
        return text if len(text) <= 110 else text[:107] + "..."

    lines = ["| task | variant | method | seed | stage | reason | last touched |", "|---|---|---|---|---|---|---|"]
    for r in failed:
        f = r.get("failure_reason") or {}
        f = f if isinstance(f, dict) else {"reason": f}
        lines.append(f"| {TASK_TITLES.get(r['task'], r['task'])} | {r['variant']} | {r['method']} | {r['seed']} | "
                     f"{cell(f.get('stage'))} | {cell(f.get('reason'))} | {cell(f.get('last_touched'))} |")
    return "\n".join(lines) + "\n"


def throughput(results: list[dict]) -> dict:
    """Successes per hour of wall time (planning + simulation) per method."""
    out = {}
    for m in sorted({r["method"] for r in results}):
        rs = [r for r in results if r["method"] == m]
        hours = sum(float(r.get("planning_wall_time_s", 0.0)) + float(r.get("sim_time_s", 0.0)) for r in rs) / 3600
        out[m] = (sum(bool(r["success"]) for r in rs) / hours) if hours > 0 else 0.0
    return out


def write_report(results: list[dict], out_dir: str | Path) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = sorted(results, key=lambda r: (r["task"], r["variant"], r["method"], r["seed"]))
    write_json_atomic(out_dir / "trials.json", {"trials": results})
    failures = failure_table(results)
    write_text_atomic(out_dir / "table.md",
                      success_table(results) + (f"\n## Failures\n\n{failures}" if failures else ""))
    tp = throughput(results)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.bar(list(tp), list(tp.values()), color=["#2a7ab9", "#b9762a", "#5a9a3c"][: len(tp)])
    ax.set_ylabel("successes per hour")
    ax.set_title("throughput by method")
    fig.tight_layout()
    with atomic_path(out_dir / "throughput.png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return {"trials": out_dir / "trials.json", "table": out_dir / "table.md", "plot": out_dir / "throughput.png"}
