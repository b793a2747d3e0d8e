"""report.html: one self-contained file (PNGs and the video inlined) that shows what a run did.

Sections follow the paper: frame selection (Fig. 3), candidates per round with code and
verdicts, contact patterns of the final policy beside the demo's estimate (Fig. 4), thigh
joints over a stable window (Fig. 6), DTW and gait metrics, and per-phase wall time (Table II).
Everything is read back from the run directory, so `maroesl report RUN_DIR` can redraw it.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from maroesl_jax.fileio import read_jsonl
from maroesl_jax.pipeline.rundir import atomic_write_text
from maroesl_jax.progress import count

MAX_INLINE_VIDEO = 24 * 2**20
SCORE = "judge score (0-100)"
PHASES = (
    ("analyze", "video analysis"),
    ("phase1", "phase 1: PPO candidates + dataset"),
    ("phase2", "phase 2: relabel + IQL candidates"),
    ("phase3", "phase 3: PPO fine-tune + final pick"),
    ("sds", "SDS loop: PPO for every candidate"),
    ("final", "final evaluation"),
)


def _img(path: Path, alt: str, width: str = "100%") -> str:
    if not path.exists():
        return f"<p class='missing'>({html.escape(alt)}: not available)</p>"
    data = base64.b64encode(path.read_bytes()).decode()
    return f"<img alt='{html.escape(alt)}' style='max-width:{width}' src='data:image/png;base64,{data}'/>"


def _video(path: Path, render_on: bool | None, note: str | None) -> str:
    if not path.exists():
        if render_on is False:
            why = "rendering is off in this run's settings (render=false; the tiny preset turns it off)"
        elif isinstance(note, str) and note.startswith("not rendered"):
            why = f"rendering failed ({note.removeprefix('not rendered: ')})"
        else:
            why = "the final evaluation has not run yet" if note is None else "final/rollout.mp4 is missing"
        return f"<p class='missing'>(no rollout video: {html.escape(why)})</p>"
    if path.stat().st_size > MAX_INLINE_VIDEO:
        return f"<p><a href='final/{html.escape(path.name)}'>rollout video</a> (too large to inline)</p>"
    data = base64.b64encode(path.read_bytes()).decode()
    return f"<video controls loop width='640' src='data:video/mp4;base64,{data}'></video>"


def _json(path: Path, default=None):
    return json.loads(path.read_text()) if path.exists() else default


def _fmt(x, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return html.escape(str(x))


def _value(v) -> str:
    """A small table cell: lists joined, floats rounded, nested dicts as key=value."""
    if isinstance(v, dict):
        return ", ".join(f"{html.escape(str(k))}={_value(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return " / ".join(_value(x) for x in v)
    return _fmt(v)


def _kv_table(d: dict, labels: dict | None = None) -> str:
    labels = labels or {}
    rows = "".join(
        f"<tr><td>{html.escape(labels.get(k, str(k)))}</td><td>{_value(v)}</td></tr>" for k, v in d.items()
    )
    return f"<table>{rows}</table>"


SPEC_LABELS = {
    "name": "gait",
    "offsets": "foot phase offsets FL / FR / RL / RR (cycles)",
    "duty": "duty factor",
    "stride_hz": "stride frequency (Hz)",
    "forward_speed": "forward speed (m/s)",
    "base_height": "trunk height (m)",
    "foot_clearance": "foot clearance in swing (m)",
}


def _summary_html(
    root: Path, run: dict, analysis: dict, final: dict | None, summary: dict, times: dict[str, float]
) -> str:
    """The page's opening: what was learned, how it held up, what it cost, where the policy came from."""
    cpu = _json(root / "final" / "sim2sim.json") or {}
    video_gait = (analysis.get("gait_spec") or {}).get("name")
    rows = []
    if final:
        got = (final.get("gait") or {}).get("majority_class")
        same = "the same" if got == video_gait else "different"
        rows.append(
            (
                "gait",
                f"learned {_fmt(got)} (majority over the final episodes), video {_fmt(video_gait)} "
                f"(read with confidence {_fmt(analysis.get('gait_confidence'), 2)}): {same}",
            )
        )
        rows.append(
            (
                "falls in MJX",
                f"{final['falls']} in {final['episodes']} episodes of {final['episode_s']:g} s "
                "(training model, nominal physics)",
            )
        )
    else:
        rows.append(("gait", f"video {_fmt(video_gait)}; no final policy yet"))
    if "falls" in cpu:
        rows.append(
            (
                "falls in CPU MuJoCo",
                f"{cpu['falls']} in {cpu['episodes']} episodes of {cpu['episode_s']:g} s "
                "(full collisions, training randomization and pushes)",
            )
        )
    elif cpu.get("error"):
        rows.append(("falls in CPU MuJoCo", "not measured: the check failed (see sim-to-sim below)"))
    else:
        rows.append(("falls in CPU MuJoCo", "not measured in this run"))
    if times:
        per_phase = ", ".join(f"{label} {times[k] / 60:.2f}" for k, label in PHASES if k in times)
        rows.append(("minutes per phase", f"{per_phase}; total {sum(times.values()) / 60:.2f}"))
    if summary:
        origin = summary.get("final_policy_from") or summary.get("mode")
        origin = {"phase1": "phase 1 (PPO)", "phase3": "phase 3 (the fine-tune)", "sds": "the SDS loop"}.get(
            origin, origin
        )
        rows.append(
            (
                "final policy",
                f"from {_fmt(origin)}, candidate {_fmt(summary.get('candidate'))}: "
                f"{_fmt(summary.get('final_pick_note') or 'the best judged candidate')}",
            )
        )
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<h2>Summary</h2><table class='summary'>{body}</table>"


def phase_of(stage: str) -> str:
    """The PHASES key a stage name belongs to (the name itself when none matches)."""
    return next((k for k, _ in PHASES if stage.startswith(k)), stage)


def phase_times(root: Path) -> dict[str, float]:
    """Summed stage wall time per phase (seconds)."""
    out: dict[str, float] = {}
    for p in sorted((root / "stages").glob("*.json")):
        phase = phase_of(p.stem)
        out[phase] = out.get(phase, 0.0) + float(json.loads(p.read_text()).get("wall_s", 0.0))
    return out


def _round_key(p: Path) -> tuple:
    return (("phase1", "phase2", "sds").index(p.parent.name), int(p.name.removeprefix("round") or 0))


def _rounds_html(root: Path) -> str:
    parts = []
    for rdir in sorted(
        [*root.glob("phase1/round*"), *root.glob("phase2/round*"), *root.glob("sds/round*")], key=_round_key
    ):
        status = _json(rdir / "compile_status.json", [])
        train = _json(root / "stages" / f"{rdir.parent.name}_{rdir.name}_train.json", {})
        stopped = {c["id"]: c["stopped"] for c in train.get("candidates", []) if c.get("stopped")}
        ranking = _json(rdir / "ranking.json")
        score, reason = {}, {}
        if ranking:
            score = dict(zip(ranking["candidate_ids"], ranking["scores"]))
            reason = dict(zip(ranking["candidate_ids"], ranking["reasons"]))
        rows = []
        for s in status:
            cid = s["id"]
            src = (rdir / f"{cid}.py").read_text() if (rdir / f"{cid}.py").exists() else ""
            compiled = "ok" if s["ok"] else f"failed: {s['error']}"
            ref = s.get("reference") or {}
            if ref.get("prefers"):
                compiled += (
                    f"; prefers the {ref['prefers']} reference"
                    if ref["prefers"] != ref["target"]
                    else f"; prefers the {ref['target']} reference (as it should)"
                )
            if cid in stopped:
                compiled += (
                    f"; training stopped: {stopped[cid]['reason']} at iteration {stopped[cid]['iteration']}"
                )
            rows.append(
                f"<tr><td>{html.escape(cid)}</td><td>{html.escape(s.get('origin') or '')}</td>"
                f"<td>{html.escape(compiled)}</td><td>{_fmt(score.get(cid), 1)}</td>"
                f"<td>{html.escape(reason.get(cid, ''))}</td></tr>"
                f"<tr><td colspan='5'><details><summary>reward code ({len(src.splitlines())} lines)</summary>"
                f"<pre>{html.escape(src)}</pre></details></td></tr>"
            )
        title = rdir.relative_to(root).as_posix()
        judge = f" (judge: {html.escape(ranking['judge'])})" if ranking else " (not judged yet)"
        parts.append(
            f"<h3>{html.escape(title)}{judge}</h3><table><tr><th>candidate</th><th>origin</th>"
            f"<th>compile</th><th>{SCORE}</th><th>reason</th></tr>{''.join(rows)}</table>"
            + _phase2_pick_html(_json(root / "stages" / f"{rdir.parent.name}_{rdir.name}_iql.json", {}))
        )
    return "".join(parts) or "<p>No candidates yet.</p>"


def _phase2_pick_html(stage: dict) -> str:
    """A phase-2 round's pick, how it was made, and the offline diagnostics behind it."""
    if not stage.get("best_id"):
        return ""
    rho = stage.get("reward_agreement") or {}
    agreement = ", ".join(f"{c} {_fmt(r, 2)}" for c, r in rho.items())
    spread = stage.get("action_spread_ratio")
    return (
        f"<p>picked {html.escape(stage['best_id'])} by {html.escape(stage.get('picked_by', 'judge'))}. "
        f"Reward-judge agreement (Spearman on the dataset): {html.escape(agreement or 'not measured')}. "
        f"Action spread of the IQL policies / the dataset's: {_fmt(spread, 2)}"
        + (" (near copies: the judge's ranking says little)" if stage.get("near_copies") else "")
        + ".</p>"
    )


ANCHOR_LABELS = {
    "kl": "anchor loss (KL to the start policy)",
    "bc": "anchor loss (squared mean-action error to the start)",
}


def _curve_rows(metrics_path: Path, cols: tuple[str, ...], n_rows: int = 6) -> str:
    """A few evenly spaced iterations of a PPO metrics log, as table rows (the whole log is in the run dir)."""
    recs = read_jsonl(metrics_path)
    if not recs:
        return ""
    picks = sorted({round(i * (len(recs) - 1) / max(n_rows - 1, 1)) for i in range(n_rows)})

    def cell(rec: dict, col: str) -> str:
        if col == "falls":  # a count of the episodes that ended, not a rate of a handful
            return f"{_fmt(rec.get('falls'), 0)} / {_fmt(rec.get('episodes'), 0)}"
        return _fmt(rec.get(col))

    return "".join(
        f"<tr><td>{int(recs[i].get('iteration') or 0)}</td>"
        + "".join(f"<td>{cell(recs[i], c)}</td>" for c in cols)
        + "</tr>"
        for i in picks
    )


def _handoff_text(tune: dict) -> str:
    if "start_std" not in tune:
        return ""
    start, fit = (sum(tune[k]) / len(tune[k]) for k in ("start_std", "iql_std"))
    how = {"iql": "IQL's own", "phase1": "IQL's, capped at the phase-1 best policy's"}.get(
        tune.get("handoff_std"), f"IQL's, capped at {_fmt(tune.get('handoff_std'), 2)}"
    )
    return (
        f" Starting action std (mean over joints): {_fmt(start, 3)}, {html.escape(how)} "
        f"(IQL's: {_fmt(fit, 3)}; setting handoff_std)."
    )


def _start_text(root: Path, tune: dict) -> str:
    """Which policy the fine-tune started from (design.phase3_start), in one sentence."""
    if tune.get("start_from", tune.get("from_phase")) == tune.get("from_phase"):
        return "warm-started from that candidate's policy and trained under its reward."
    start = _json(root / "stages" / "phase3_start.json", {})
    return (
        "trained under its reward from the best phase-1 policy: " + html.escape(start.get("note", "")) + "."
    )


def _phase3_html(root: Path) -> str:
    """What phase 3 started from, how its training went, and the judge's comparison with the phase-1 best."""
    tune = _json(root / "stages" / "phase3_finetune.json")
    if not tune:
        return ""
    parts = [
        f"<h3>phase 3: PPO fine-tune of {html.escape(str(tune.get('candidate')))} "
        f"(the best {html.escape(str(tune.get('from_phase', '?')).replace('phase', 'phase-'))} candidate)</h3>"
        f"<p>{tune.get('iterations', '?')} iterations, {count(tune.get('env_steps') or 0)} env steps, "
        + _start_text(root, tune)
        + _handoff_text(tune)
        + "</p>"
    ]
    anchor = ((_json(root / "run.json", {}).get("config") or {}).get("finetune") or {}).get("anchor", "none")
    cols = {
        "step_reward": "step reward",
        "episode_return": "episode return",
        "falls": "falls / episodes ended in the iteration (training: sampled actions, randomization, pushes)",
        "action_std": "action std",
        **({"anchor_loss": ANCHOR_LABELS[anchor]} if anchor in ANCHOR_LABELS else {}),
    }
    rows = _curve_rows(root / "phase3" / "ppo" / "metrics" / "candidate_0.jsonl", tuple(cols))
    if rows:
        head = "".join(f"<th>{html.escape(label)}</th>" for label in ("iteration", *cols.values()))
        parts.append(f"<table><tr>{head}</tr>{rows}</table>")
    ranking = _json(root / "phase3" / "pick" / "ranking.json")
    pick = _json(root / "stages" / "phase3_pick.json", {})
    if ranking:
        evals = pick.get("evals", {})
        body = "".join(
            f"<tr><td>{html.escape(cid)}</td><td>{_fmt(score, 1)}</td>"
            f"<td>{_fmt(evals.get(cid, {}).get('falls'))} / {_fmt(evals.get(cid, {}).get('episodes'))}</td>"
            f"<td>{_fmt(evals.get(cid, {}).get('forward_speed'), 2)}</td><td>{html.escape(reason)}</td></tr>"
            for cid, score, reason in zip(ranking["candidate_ids"], ranking["scores"], ranking["reasons"])
        )
        parts.append(
            f"<h3>final pick (judge: {html.escape(ranking.get('judge', '?'))})</h3><table><tr><th>policy</th>"
            f"<th>{SCORE}</th><th>falls / episodes</th><th>speed (m/s)</th><th>reason</th></tr>{body}</table>"
            f"<p>{html.escape(pick.get('note', ''))}</p>"
        )
    return "".join(parts)


def _designer_frames(root: Path, mode: str | None) -> str:
    if mode == "sds":
        return "<p>64 uniformly sampled frames (shown to the SDS-style designer):</p>" + _img(
            root / "frames" / "grid_sds64.png", "SDS grid", "70%"
        )
    return "<p>Motion-aware frames (shown to the designer):</p>" + _img(
        root / "frames" / "grid_motion.png", "motion grid", "70%"
    )


def _sim2sim_html(root: Path, final: dict | None) -> str:
    cpu = _json(root / "final" / "sim2sim.json")
    if not cpu:
        return (
            "<p class='missing'>(no sim-to-sim check in this run: "
            "<code>experiments/sim_to_sim.py POLICY_DIR</code> runs one)</p>"
        )
    if "error" in cpu:
        return (
            f"<p class='missing'>(the sim-to-sim check failed: {html.escape(cpu['error'])}; "
            f"{html.escape(cpu.get('hint', ''))})</p>"
        )
    # Menagerie's Go2 (a model we did not write) beside ours, where it ran
    men = _json(root / "final" / "sim2sim_menagerie.json") or {}
    ran = "falls" in men
    mjx = final or {}
    rows = [
        ("falls", "falls", mjx.get("falls")),
        ("fall-free episodes", "fall_free_episodes", mjx.get("fall_free_episodes")),
        ("forward speed (m/s)", "mean_forward_speed", mjx.get("mean_forward_speed")),
        ("gait class (majority)", "majority_class", (mjx.get("gait") or {}).get("majority_class")),
        ("gait-match score (0-1)", "gait_score", mjx.get("gait_score")),
    ]
    body = "".join(
        f"<tr><td>{html.escape(label)}</td><td>{_fmt(a)}</td><td>{_fmt(cpu.get(k))}</td>"
        + (f"<td>{_fmt(men.get(k))}</td>" if ran else "")
        + "</tr>"
        for label, k, a in rows
    )
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in cpu.get("notes", []))
    why_not = men.get("skipped") or men.get("error")
    men_note = (
        f"<p>CPU MuJoCo Menagerie: {html.escape(men.get('protocol', ''))}.</p>"
        if ran
        else f"<p class='missing'>(not run on MuJoCo Menagerie's Go2: {html.escape(why_not)})</p>"
        if why_not
        else ""
    )
    head = "<th></th><th>MJX</th><th>CPU MuJoCo</th>" + ("<th>CPU MuJoCo, Menagerie Go2</th>" if ran else "")
    return (
        f"<p>{cpu['episodes']} x {cpu['episode_s']:.0f} s in each. MJX: the training model (feet-only "
        f"collisions), nominal physics. CPU: {html.escape(cpu.get('protocol', ''))}.</p>{men_note}"
        f"<table><tr>{head}</tr>{body}</table>" + (f"<ul>{notes}</ul>" if notes else "")
    )


# The page's stylesheet and the note under the wall times, verbatim (line breaks included).
_STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222} "
    "table{border-collapse:collapse;margin:.5em 0}\n"
    "td,th{border:1px solid #ccc;padding:3px 8px;vertical-align:top;font-size:14px} "
    "pre{font-size:12px;background:#f6f6f6;padding:6px;overflow:auto}\n"
    ".missing{color:#777} h2{border-bottom:1px solid #ddd} .summary th{text-align:left;background:#f3f3f3}"
)
_TIME_NOTE = (
    "Sum of the stages of each phase, compiles included; a resumed stage counts its finishing attempt and "
    "the killed attempts' time up to their last checkpoint or stored evaluation.\n"
    "Rollouts for the judge and the final evaluation run in MJX on the training model (feet-only "
    "collisions, no\nrandomization); the sim-to-sim section above has the stricter CPU MuJoCo check."
)


def _phase_time_rows(times: dict) -> str:
    """The wall-time table's rows, in PHASES order, for the phases that ran."""
    return "".join(
        f"<tr><td>{html.escape(label)}</td><td>{times[k] / 60:.2f}</td></tr>"
        for k, label in PHASES
        if k in times
    )


def _final_metrics_rows(final: dict, gait: dict, spec: dict, summary: dict) -> str:
    """The gait-metrics table's rows: final/eval.json's numbers beside the demo's."""
    items = [
        ("episodes x seconds", f"{final['episodes']} x {final['episode_s']:.0f}"),
        ("falls", final["falls"]),
        ("fall-free episodes", final["fall_free_episodes"]),
        ("forward speed (m/s)", final["mean_forward_speed"]),
        ("commanded speed (m/s)", final["commanded_speed"]),
        ("gait class (majority)", gait.get("majority_class")),
        ("demo gait", spec.get("name")),
        ("stride frequency (Hz)", gait.get("stride_hz")),
        ("demo stride (Hz)", spec.get("stride_hz")),
        ("duty factor", gait.get("duty")),
        ("phase-offset error (cycles)", final.get("phase_offset_error")),
        ("gait-match score (0-1)", final.get("gait_score")),
        (
            "trunk height mean / p10 (m)",
            f"{_fmt(final.get('base_height_mean'))} / {_fmt(final.get('base_height_p10'))}",
        ),
        ("keypoint DTW to demo", final.get("dtw")),
        ("DTW note", final.get("dtw_note")),
        ("video-feature DTW to the clip", final.get("video_dtw")),
        ("video DTW note", final.get("video_dtw_note")),
        ("final policy", summary.get("final_pick_note")),
    ]
    return "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>" for k, v in items)


def render_report(root: str | Path) -> str:
    root = Path(root)
    run = _json(root / "run.json", {})
    analysis = _json(root / "analysis.json", {})
    final = _json(root / "final" / "eval.json")
    summary = _json(root / "summary.json", {})
    times = phase_times(root)
    gait = (final or {}).get("gait") or {}
    spec = analysis.get("gait_spec", {})
    time_rows = _phase_time_rows(times)
    total = sum(times.values())
    metrics_rows = _final_metrics_rows(final, gait, spec, summary) if final else ""
    status = "finished" if summary else "in progress (rerun the same command to continue)"
    gait_read = (
        f"<b>{html.escape(str(analysis.get('gait')))}</b> "
        f"(confidence {_fmt(analysis.get('gait_confidence'), 2)})"
    )
    policy_at = html.escape(str(summary.get("policy_rel") or summary.get("policy", "-")))
    policy_at += " (in this run folder)" if summary.get("policy_rel") else ""
    contacts = _img(root / "final" / "contacts_policy.png", "policy contacts") + _img(
        root / "final" / "contacts_demo.png", "demo contacts"
    )
    rollout = _video(
        root / "final" / "rollout.mp4", (run.get("config") or {}).get("render"), (final or {}).get("video")
    )
    device = html.escape(str(run.get("versions", {}).get("device", "?")))
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>maroesl-jax run: {html.escape(root.name)}</title>
<style>{_STYLE}</style></head><body>
<h1>maroesl-jax run: {html.escape(root.name)}</h1>
<p>Mode: <b>{html.escape(run.get("mode", "?"))}</b>. Video: {html.escape(run.get("video", "?"))}
(sha256 {html.escape(str(run.get("video_sha256", ""))[:12])}). Status: {status}.</p>
{_summary_html(root, run, analysis, final, summary, times)}
<details><summary>versions</summary>{_kv_table(run.get("versions", {}))}</details>
<h2>Video analysis and frame selection</h2>
<p>Estimated gait: {gait_read},
stride {_fmt(analysis.get("stride_hz"), 2)} Hz. The gait the rewards were written for:</p>
{_kv_table(spec, SPEC_LABELS)}
{_img(root / "frames" / "selection.png", "motion-aware vs uniform selection")}
{_designer_frames(root, run.get("mode"))}
<h2>Candidates per round</h2>{_rounds_html(root)}{_phase3_html(root)}
<h2>Final policy</h2>
<p>Candidate {html.escape(str(summary.get("candidate", "-")))}; policy at {policy_at}</p>
<h3>Contact pattern (policy vs demo estimate; blue = stance; rows FL, FR, RL, RR)</h3>
{contacts}
<h3>Thigh joint positions over a stable window</h3>{_img(root / "final" / "thigh_joints.png", "thigh joints")}
<h3>Gait metrics and DTW</h3><table>{metrics_rows or "<tr><td>not evaluated yet</td></tr>"}</table>
<h3>Sim-to-sim: the final policy in CPU MuJoCo</h3>{_sim2sim_html(root, final)}
<h3>Rollout</h3>{rollout}
<h2>Wall time per phase (minutes)</h2>
<p>{_TIME_NOTE}</p><table><tr><th>phase</th><th>minutes</th></tr>{time_rows}
<tr><td><b>total</b></td><td><b>{total / 60:.2f}</b></td></tr></table>
<p>Device: {device}. Stage details are in stages/*.json; events in events.jsonl.</p>
</body></html>"""


def write_report(root: str | Path) -> Path:
    root = Path(root)
    return atomic_write_text(root / "report.html", render_report(root))
