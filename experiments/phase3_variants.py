"""Phase 3 again, with other fine-tune settings, on a finished `learn` run: which settings let the
fine-tune beat the phase-1 policy?

    python experiments/phase3_variants.py runs/learn_bound \\
        --variant iqlstd handoff_std=iql \\
        --variant noanchor finetune.anchor=none finetune.anchor_coef=0 \\
        --variant fromiql design.phase3_start=iql  # GPU, after `gpu_pending.sh learn-bound`
    python experiments/phase3_variants.py /tmp/tiny_run --variant long finetune.num_iterations=4  # CPU, tiny run

Each variant is a new run directory <run>__<tag> that holds the original's phases 1 and 2 (copied;
dataset parts and checkpoints hard-linked where possible: they are never written again) and the original's config
with the overrides applied; `learn` then resumes it, so only the fine-tune, the final pick and the
final evaluation run. Only `finetune.*`, `handoff_std` and `design.phase3_start` may change: the
reused phases were made with the rest.
A variant directory that exists is resumed, not rebuilt. The run's video must still exist at the
path its run.json names (its hash is checked). Prints one JSON line per variant, and the base run's
line first: the fine-tune's judge score beside the phase-1 best's, which one was kept, and the
fine-tune's last logged training numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

LINK_MIN_BYTES = 1 << 20
# Everything phase 3 and later writes; the variant redoes it.
REDONE = ("phase3", "final", "summary.json", "report.html")
REDONE_STAGES = ("phase3_", "final_")  # final_eval, final_sim2sim: the report's "final" phase
PHASE3_SETTINGS = {"finetune", "handoff_std"}  # what only phase 3 reads
PHASE3_DESIGN = {"phase3_start"}  # ... and of the design section


def _write_once(root: Path, src: str) -> bool:
    """Dataset parts and checkpoints: files that are only ever replaced whole, never appended to.
    Judged by the path inside the run dir, so a parent folder's name cannot make events.jsonl one."""
    rel = Path(src).relative_to(root)
    return rel.suffix not in (".json", ".jsonl") and (rel.suffix == ".npz" or "checkpoints" in rel.parts[:-1])


def _link_or_copy(root: Path):
    """copytree's copy function: hard links for large write-once files (they can be GBs), copies otherwise,
    so a file that the variant's resumed run appends to or rewrites stays the original run's own."""

    def copy(src: str, dst: str) -> None:
        if os.path.getsize(src) >= LINK_MIN_BYTES and _write_once(root, src):
            try:
                os.link(src, dst)
                return
            except OSError:  # another file system, or links not allowed
                pass
        shutil.copy2(src, dst)

    return copy


def _events_before_phase3(events: Path) -> str:
    """The original's event log without what the variant redoes, so its summary does not count
    phase 3 and the final evaluation as resumed stages."""
    from maroesl_jax.fileio import read_jsonl

    return "".join(
        json.dumps(rec) + "\n"
        for rec in read_jsonl(events)
        if rec.get("event") != "done" and not str(rec.get("stage", "")).startswith(REDONE_STAGES)
    )


def _skip_redone(root: Path):
    """copytree's ignore: what phase 3 and later wrote, at the run's top level and in stages/."""

    def ignore(src: str, names: list[str]) -> set[str]:
        if Path(src) == root:
            return set(REDONE) & set(names)
        if Path(src) == root / "stages":
            return {n for n in names if n.startswith(REDONE_STAGES)}
        return set()

    return ignore


def make_variant(run_dir: Path, tag: str, sets: list[str]) -> tuple[Path, object]:
    """(variant run dir, its LearnConfig): the run's phases 1-2 with `sets` applied to the fine-tune."""
    from maroesl_jax.pipeline.config import apply_overrides, config_from_dict, config_to_dict, parse_set_flags

    overrides = parse_set_flags(sets)
    design = overrides.get("design", {})
    other = sorted(set(overrides) - PHASE3_SETTINGS - {"design"}) + [
        f"design.{k}" for k in sorted(set(design) - PHASE3_DESIGN)
    ]
    if other:
        raise SystemExit(
            f"variant {tag}: only finetune.*, handoff_std and design.phase3_start can change (phases 1 "
            f"and 2 are reused); got {', '.join(other)}"
        )
    record = json.loads((run_dir / "run.json").read_text())
    # A run recorded before handoff_std existed handed IQL's own std over, and one before
    # design.phase3_start fine-tuned the IQL policy: keep that as its base.
    base = {"handoff_std": "iql", **record["config"]}
    base["design"] = {"phase3_start": "iql", **base.get("design", {})}
    cfg = apply_overrides(config_from_dict(base), overrides)
    dst = run_dir.parent / f"{run_dir.name}__{tag}"
    if (dst / "run.json").exists():
        old = json.loads((dst / "run.json").read_text())
        if old.get("variant", {}).get("sets") != sets:
            raise SystemExit(
                f"{dst} holds variant {tag} with other settings ({old.get('variant')}); "
                "remove it or pick another tag"
            )
        return dst, cfg
    if dst.exists():
        raise SystemExit(f"{dst} exists but is not a variant of {run_dir}; remove it or pick another tag")
    # Built beside and renamed when complete: a copy cut short by a kill is never taken for a variant.
    partial = dst.with_name(dst.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(run_dir, partial, ignore=_skip_redone(run_dir), copy_function=_link_or_copy(run_dir))
    (partial / "events.jsonl").write_text(_events_before_phase3(run_dir / "events.jsonl"))
    record.update(config=config_to_dict(cfg), variant=dict(of=str(run_dir), tag=tag, sets=sets))
    (partial / "run.json").write_text(json.dumps(record, indent=1))
    (partial / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=1))
    os.replace(partial, dst)
    return dst, cfg


def _line(label: str, run_dir: Path, summary: dict) -> dict:
    pick = json.loads((run_dir / "stages" / "phase3_pick.json").read_text())
    tuned = next(c for c in pick["scores"] if c.startswith("finetuned-"))
    start = next(c for c in pick["scores"] if c != tuned)
    tune = json.loads((run_dir / "stages" / "phase3_finetune.json").read_text())
    last = (tune.get("candidates") or [{}])[0].get("final") or {}
    start_std = tune.get("start_std")
    return dict(
        variant=label,
        run_dir=str(run_dir),
        finetune_score=pick["scores"][tuned],
        start_from=tune.get("start_from", tune.get("from_phase")),
        handoff_std=tune.get(
            "handoff_std", "iql (before handoff_std)" if tune.get("from_phase") == "phase2" else None
        ),
        start_std_mean=sum(start_std) / len(start_std) if start_std else None,
        phase1_score=pick["scores"][start],
        kept=summary.get("final_policy_from"),
        finetune_eval=pick["evals"].get(tuned),
        finetune_minutes=round(tune.get("wall_s", 0.0) / 60, 2),
        last_iteration={
            k: last.get(k)
            for k in (
                "iteration",
                "step_reward",
                "episode_return",
                "fall_rate",
                "action_std",
                "anchor_loss",
                "kl",
            )
        },
        final_gait=(summary["final"].get("gait") or {}).get("majority_class"),
        final_falls=summary["final"]["falls"],
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_dir", help="a finished `maroesl learn` run directory")
    ap.add_argument(
        "--variant",
        nargs="+",
        action="append",
        default=[],
        metavar=("TAG", "SECTION.FIELD=VALUE"),
        help="a tag and its finetune.* overrides (repeatable)",
    )
    args = ap.parse_args(argv)
    from maroesl_jax.pipeline.learn import PipelineError, learn
    from maroesl_jax.pipeline.rundir import RunDirError

    run_dir = Path(args.run_dir)
    if not (run_dir / "summary.json").exists():
        print(
            f"{run_dir}: no summary.json; finish the run first (rerun the same `maroesl learn` command)",
            file=sys.stderr,
        )
        return 2
    for stage in ("phase3_finetune", "phase3_pick"):
        if not (run_dir / "stages" / f"{stage}.json").exists():
            print(
                f"{run_dir}: no stages/{stage}.json; variants need a `maroesl learn` run with the final pick "
                "(design.final_guard on, the default), not a baseline-sds run",
                file=sys.stderr,
            )
            return 2
    if not args.variant:
        print("give at least one --variant TAG finetune.FIELD=VALUE", file=sys.stderr)
        return 2
    record = json.loads((run_dir / "run.json").read_text())
    print(json.dumps(_line("base", run_dir, json.loads((run_dir / "summary.json").read_text()))), flush=True)
    for tag, *sets in args.variant:
        try:
            dst, cfg = make_variant(run_dir, tag, sets)
            summary = learn(
                record["video"],
                dst,
                cfg,
                gait_hint=record.get("gait_hint"),
                task_hint=record.get("task_hint") or "",
            )
        except ValueError as e:  # a setting that does not validate, or bad data met on the way
            print(f"variant {tag}: {e}", file=sys.stderr)
            return 2
        except (PipelineError, RunDirError) as e:
            print(
                f"variant {tag}: {e}; what finished is kept, rerun the same command to resume",
                file=sys.stderr,
            )
            return 1
        print(json.dumps(dict(_line(tag, dst, summary), sets=sets)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
