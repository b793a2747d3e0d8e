"""The paper's Table II for our clips: MA-ROESL (`learn`) against the SDS-style loop
(`baseline-sds`) at equal candidate counts, per skill, and a gait-fidelity table.

    python experiments/paper_comparison.py --demos demos --out runs/compare          # GPU: every clip, both
    python experiments/paper_comparison.py --video my_clip.mp4 --out runs/compare --only maroesl
    python experiments/paper_comparison.py --out runs/compare --table-only           # tables from what exists
    python experiments/paper_comparison.py --summary a/summary.json --summary b/summary.json --table-only

Each (clip, method) is a run directory <out>/<clip>/<maroesl|sds>: rerunning resumes it and
finished runs are only read, so the work can be spread over several GPU calls (--only, --clips;
one `learn` takes about 8 minutes on an H100). `--summary FILE` adds runs made elsewhere (e.g. the
summary_*.json that benchmarks/gpu_pending.sh learn-* / sds-* copy back). Both methods see the same
design rounds and candidate counts (the same LearnConfig). Writes <out>/table2.md and prints it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

METHODS = ("maroesl", "sds")
LABELS = {"maroesl": "MA-ROESL (`learn`)", "sds": "SDS-style (`baseline-sds`)"}


def _clip_name(summary: dict) -> str:
    return Path(summary.get("video") or summary.get("run_dir", "?")).stem


def _minutes(summary: dict, with_final: bool = True) -> float:
    """Summed stage minutes; with_final=False leaves out the final evaluation (final_* stages),
    the same work for both methods, so the rest is the cost of learning the skill."""
    return (
        sum(v for k, v in summary.get("stage_times", {}).items() if with_final or not k.startswith("final"))
        / 60.0
    )


def _reduction(ours: float | None, sds: float | None) -> str:
    return f"{100.0 * (1.0 - ours / sds):.0f} %" if ours is not None and sds else "-"


def _phase_minutes(summary: dict) -> dict[str, float]:
    from maroesl_jax.pipeline.report import phase_of

    out: dict[str, float] = {}
    for stage, seconds in summary.get("stage_times", {}).items():
        out[phase_of(stage)] = out.get(phase_of(stage), 0.0) + seconds / 60.0
    return out


def _fmt(x, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def time_table(runs: dict[tuple[str, str], dict]) -> str:
    """Summed phase minutes per skill and method, the reduction, and where the time went."""
    clips = sorted({c for c, _ in runs})
    lines = [
        "| skill (clip) | card | MA-ROESL (min) | SDS-style (min) | reduction | MA-ROESL without final "
        "eval | SDS-style without final eval | reduction |",
        "| --- | --- |" + " ---: |" * 6,
    ]
    for clip in clips:
        ours, sds = runs.get((clip, "maroesl")), runs.get((clip, "sds"))
        cells = []
        for with_final in (True, False):
            a = _minutes(ours, with_final) if ours else None
            b = _minutes(sds, with_final) if sds else None
            cells += [_fmt(a), _fmt(b), _reduction(a, b)]
        cards = sorted({r.get("device", "?") for r in (ours, sds) if r})
        lines.append(f"| {clip} | {', '.join(cards)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| skill (clip) | method | "
        + " | ".join(("analyze", "phase 1", "phase 2", "phase 3", "SDS rounds", "final eval"))
        + " |",
        "| --- | --- |" + " ---: |" * 6,
    ]
    for clip in clips:
        for m in METHODS:
            if (clip, m) in runs:
                ph = _phase_minutes(runs[(clip, m)])
                cells = [_fmt(ph.get(k)) for k in ("analyze", "phase1", "phase2", "phase3", "sds", "final")]
                lines.append(f"| {clip} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def round_minutes(summary: dict) -> dict[str, float]:
    """Minutes per design round ("phase1 round0", "phase2 round1", "sds round2", ...): its
    design, training (PPO or IQL + rollouts) and judge stages summed."""
    out: dict[str, float] = {}
    for stage, seconds in summary.get("stage_times", {}).items():
        m = re.fullmatch(r"(phase1|phase2|sds)_round(\d+)_\w+", stage)
        if m:
            name = f"{m.group(1)} round{m.group(2)}"
            out[name] = out.get(name, 0.0) + seconds / 60.0
    return out


def round_cost_table(runs: dict[tuple[str, str], dict]) -> str:
    """What one more design round costs: an SDS round trains its candidates online, a MA-ROESL
    phase-2 round offline. Every SDS round compiles a new PPO program (new reward code); a
    phase-2 round reuses the first one's IQL program, so its later rounds are cheaper."""
    lines = [
        "| skill (clip) | method | minutes per round | later rounds, mean |",
        "| --- | --- | --- | ---: |",
    ]
    for clip, m in sorted(runs):
        rounds = round_minutes(runs[(clip, m)])
        kind = "phase2" if m == "maroesl" else "sds"
        later = [v for k, v in rounds.items() if k.startswith(kind) and not k.endswith("round0")]
        cells = ", ".join(
            f"{k} {v:.2f}" for k, v in sorted(rounds.items(), key=lambda kv: _round_order(kv[0]))
        )
        lines.append(f"| {clip} | {m} | {cells} | {_fmt(sum(later) / len(later)) if later else '-'} |")
    return "\n".join(lines)


def _round_order(name: str) -> tuple[int, int]:
    kind, rnd = name.split(" round")
    return (("phase1", "phase2", "sds").index(kind), int(rnd))


def fidelity_table(runs: dict[tuple[str, str], dict]) -> str:
    """Does the final policy do the clip's skill? Class, falls, gait match, speed, DTW."""
    lines = [
        "| skill (clip) | method | clip gait | policy gait | falls / episodes | gait score | phase-offset "
        "error | duty | speed (command) m/s | keypoint DTW | CPU MuJoCo falls / gait | final policy |",
        "| --- | --- | --- | --- | --- | ---: | ---: | ---: | --- | ---: | --- | --- |",
    ]
    for clip, m in sorted(runs):
        r = runs[(clip, m)]
        f, demo = r.get("final", {}), r.get("demo_spec") or {}
        gait = f.get("gait") or {}
        speed = f"{_fmt(f.get('mean_forward_speed'))} ({_fmt(f.get('commanded_speed'))})"
        pick = r.get("final_policy_from", "sds" if m == "sds" else "phase3")
        cpu = r.get("sim2sim")
        cpu_cell = (
            f"{cpu['falls']} / {cpu.get('majority_class') or '?'}"
            if cpu and "falls" in cpu
            else "failed"
            if cpu
            else "-"
        )
        lines.append(
            f"| {clip} | {m} | {demo.get('name', '?')} | {gait.get('majority_class', '?')} | "
            f"{f.get('falls', '?')} / {f.get('episodes', '?')} | {_fmt(f.get('gait_score'), 3)} | "
            f"{_fmt(f.get('phase_offset_error'), 3)} | {_fmt(gait.get('duty'), 3)} | {speed} | "
            f"{_fmt(f.get('dtw'), 3)} | {cpu_cell} | {pick} |"
        )
    return "\n".join(lines)


def tables(runs: dict[tuple[str, str], dict]) -> str:
    if not runs:
        return "no finished runs yet"
    text = (
        "Summed phase time per skill (minutes, compiles included; card: the machine that finished the run):\n\n"
        + time_table(runs)
        + "\n\nMinutes per design round (design + training + judge, compiles included; the later rounds "
        "are what one more round costs):\n\n"
        + round_cost_table(runs)
        + "\n\nGait fidelity of the final policies (final evaluation in MJX, nominal physics):\n\n"
        + fidelity_table(runs)
    )
    resumed = [
        f"{clip} / {m}: {', '.join(r['resumed_stages'])}"
        for (clip, m), r in sorted(runs.items())
        if r.get("resumed_stages")
    ]
    if resumed:
        text += (
            "\n\nResumed stages (each counts its finishing attempt and the killed attempts' time up to their "
            "last checkpoint or stored evaluation; work a kill lost is counted once, where it was redone):\n"
            + "\n".join(f"- {x}" for x in resumed)
        )
    return text


def _read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def collect(out: Path, extra: list[str]) -> dict[tuple[str, str], dict]:
    """Summaries by (clip, method): <out>/<clip>/<method>/summary.json (only the method folders, not
    e.g. experiments/phase3_variants.py's <method>__<tag> copies) and the extra files."""
    runs, where = {}, {}
    found = sorted(p for m in METHODS for p in out.glob(f"*/{m}/summary.json"))
    known = {f.resolve() for f in found}
    for path in found + [Path(p) for p in extra if Path(p).resolve() not in known]:
        s = _read(path)
        if s is None:
            raise SystemExit(f"{path}: no such summary file")
        if s.get("mode") not in METHODS:
            raise SystemExit(f"{path}: not a learn / baseline-sds summary (mode {s.get('mode')!r})")
        key = (_clip_name(s), s["mode"])
        if key in where:
            raise SystemExit(
                f"{path} and {where[key]} are both {LABELS[key[1]]} on {key[0]}: "
                "pass one of them (the table has one run per clip and method)"
            )
        runs[key], where[key] = s, path
    return runs


def _known_gait(clip: Path) -> str | None:
    """The gait of a `maroesl demo-clips` clip, from the ground truth beside it: from a side view
    of our renders trot and pace look alike, and learn trains no guess (both methods get it)."""
    truth = clip.with_suffix(".json")
    if not truth.exists():
        return None
    try:
        return json.loads(truth.read_text())["gait_spec"]["name"]
    except (ValueError, KeyError, TypeError):
        return None


def run_missing(clips: list[Path], methods: list[str], out: Path, cfg) -> list[str]:
    """Run (or resume) every (clip, method) without a summary; returns the failures as lines."""
    from maroesl_jax.pipeline.learn import PipelineError, baseline_sds, learn
    from maroesl_jax.pipeline.rundir import RunDirError

    failed = []
    for clip in clips:
        for m in methods:
            run_dir = out / clip.stem / m
            if (run_dir / "summary.json").exists():
                continue
            print(f"[compare] {clip.stem}: {LABELS[m]} -> {run_dir}", file=sys.stderr, flush=True)
            try:
                (learn if m == "maroesl" else baseline_sds)(clip, run_dir, cfg, gait_hint=_known_gait(clip))
            # One failed skill (a bad clip, a refused run dir, a full disk) must not cost the others.
            except (PipelineError, RunDirError, ValueError, OSError) as e:
                failed.append(f"{clip.stem} / {m}: {type(e).__name__}: {e}")
                print(
                    f"[compare] {clip.stem} / {m} failed: {e} (kept in {run_dir}; rerun to resume)",
                    file=sys.stderr,
                    flush=True,
                )
    return failed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--out", required=True, help="comparison directory: <out>/<clip>/<method> run dirs, table2.md"
    )
    ap.add_argument("--demos", default=None, help="folder of clips (*.mp4), e.g. from `maroesl demo-clips`")
    ap.add_argument("--video", action="append", default=[], help="a user clip (repeatable)")
    ap.add_argument(
        "--clips", default=None, help="comma-separated clip names to run from --demos (default: all)"
    )
    ap.add_argument("--only", choices=METHODS, default=None, help="run one method only")
    ap.add_argument(
        "--summary", action="append", default=[], help="a summary.json made elsewhere (repeatable)"
    )
    ap.add_argument("--table-only", action="store_true", help="run nothing; tables from what is finished")
    ap.add_argument("--preset", choices=("default", "tiny"), default="default")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    if not args.table_only:
        clips = [Path(v) for v in args.video]
        if args.demos:
            wanted = set(args.clips.split(",")) if args.clips else None
            clips += [p for p in sorted(Path(args.demos).glob("*.mp4")) if wanted is None or p.stem in wanted]
        if not clips:
            raise SystemExit(
                "no clips: give --demos DIR (e.g. `maroesl demo-clips --out demos`) or --video FILE, "
                "or --table-only"
            )
        from maroesl_jax.compile_cache import enable_compilation_cache
        from maroesl_jax.pipeline.config import resolve_config

        enable_compilation_cache()
        cfg = resolve_config(args.preset, None, args.set)
        failed = run_missing(clips, [args.only] if args.only else list(METHODS), out, cfg)
    text = tables(collect(out, args.summary))
    if failed:
        text += "\n\nFailed (rerun the same command to resume):\n" + "\n".join(f"- {f}" for f in failed)
    (out / "table2.md").write_text(text + "\n")
    print(text)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
