"""Where a `learn` (or `baseline-sds`) run's time went: compile vs run, stage by stage.

    python benchmarks/learn_profile.py RUN_DIR_OR_SUMMARY [...] [--markdown]

Reads each finished stage's record (`stages/NAME.json`, or `stage_profile` in summary.json):
its wall time and JAX's own compile timings for it (trace + lowering + backend compile, a
persistent-cache load counted as a backend compile; maroesl_jax.compile_clock). Running time is
wall minus compile. Stages are grouped by phase. Prints one JSON line per run, or with
--markdown the table for benchmarks/RESULTS.md.

A CPU sim-to-sim check started beside the MJX final evaluation (pipeline.cpu_checks) has a stage
time that is only the wait for it; its own time (`background_wall_s` of final/sim2sim*.json) is
reported as `beside_s`, outside the total.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from maroesl_jax.pipeline.cpu_checks import STAGES as CPU_CHECKS
from maroesl_jax.pipeline.rundir import RunDir

GROUPS = (
    ("video + design", r"^(analyze|.*_design)$"),
    ("phase 1 train", r"^phase1_.*_train$"),
    ("judge", r"_judge$|_pick$|^phase3_start$"),  # phase 3's start judges two policies too
    ("phase 2 IQL", r"^phase2_.*_iql$"),
    ("phase 3 fine-tune", r"^phase3_finetune$"),
    ("SDS rounds", r"^sds_.*_train$"),
    ("final evaluation", r"^final_eval$"),
    ("CPU sim-to-sim", r"^final_sim2sim"),
)


def load_profile(path: Path) -> tuple[str, dict[str, dict]]:
    """(label, {stage: {wall_s, compile_s, ...}}) from a run dir or its summary.json."""
    path = Path(path)
    if path.is_dir() and (path / "stages").is_dir():
        stages = RunDir(path).stage_profile()
        for stage, result in CPU_CHECKS.values():
            beside = _background_s(path / result)
            if stage in stages and beside is not None:
                stages[stage]["beside_s"] = beside
        return path.name, stages
    summary = json.loads((path / "summary.json" if path.is_dir() else path).read_text())
    stages = summary.get("stage_profile") or {k: {"wall_s": v} for k, v in summary["stage_times"].items()}
    return Path(summary.get("run_dir", path)).name, stages


def _background_s(result: Path) -> float | None:
    try:
        return float(json.loads(result.read_text())["background_wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def group_of(stage: str) -> str:
    return next((g for g, rx in GROUPS if re.search(rx, stage)), "other")


def profile_rows(stages: dict[str, dict]) -> list[dict]:
    """One row per group (in pipeline order), then the total; None where compile was not timed."""
    rows: dict[str, dict] = {}
    for name, rec in stages.items():
        row = rows.setdefault(
            group_of(name),
            dict(wall_s=0.0, compile_s=0.0, earlier_s=0.0, n_compiles=0, cache_hits=0, stages=[], timed=True),
        )
        row["wall_s"] += rec["wall_s"]
        if "beside_s" in rec:
            row["beside_s"] = row.get("beside_s", 0.0) + rec["beside_s"]
        row["stages"].append(name)
        if "compile_s" not in rec:  # a record from before compile timings
            row["timed"] = False
            continue
        # A resumed stage's wall time includes killed attempts; its compile timing is the last
        # attempt's, so its running time is that attempt's wall minus its compile.
        row["compile_s"] += rec["compile_s"]
        row["earlier_s"] += rec["wall_s"] - rec.get("attempt_wall_s", rec["wall_s"])
        row["n_compiles"] += rec.get("n_compiles", 0)
        row["cache_hits"] += rec.get("cache_hits", 0)
    order = [g for g, _ in GROUPS] + ["other"]
    out = [dict(group=g, **rows[g]) for g in order if g in rows]
    total = dict(
        group="total",
        wall_s=sum(r["wall_s"] for r in out),
        compile_s=sum(r["compile_s"] for r in out),
        earlier_s=sum(r["earlier_s"] for r in out),
        n_compiles=sum(r["n_compiles"] for r in out),
        cache_hits=sum(r["cache_hits"] for r in out),
        stages=[],
        timed=all(r["timed"] for r in out),
    )
    for r in out + [total]:
        r["run_s"] = r["wall_s"] - r["earlier_s"] - r["compile_s"] if r["timed"] else None
        if not r["timed"]:
            r["compile_s"] = None
    return out + [total]


def markdown(label: str, rows: list[dict]) -> str:
    def s(x):
        return "-" if x is None else f"{x:.1f}"

    lines = [
        f"**{label}**",
        "",
        "| part | wall s | compile s | run s | compiles (cache loads) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {s(r['wall_s'])} | {s(r['compile_s'])} | {s(r['run_s'])} | "
            f"{r['n_compiles']} ({r['cache_hits']}) |"
        )
    beside = [r for r in rows if "beside_s" in r]
    if beside:
        lines += ["", "Ran beside the MJX final evaluation (its row above is the wait only): "]
        lines[-1] += ", ".join(f"{r['group']} {r['beside_s']:.1f} s" for r in beside) + "."
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR_OR_SUMMARY")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    for path in args.runs:
        label, stages = load_profile(path)
        rows = profile_rows(stages)
        print(markdown(label, rows) + "\n" if args.markdown else json.dumps(dict(run=label, rows=rows)))


if __name__ == "__main__":
    main()
