"""The design stages of a round: the designer proposes K rewards, each is compiled and checked on
kinematic reference gaits; after the judge, its verdict goes back to the designer as feedback.

A round's files: `<phase>/round<r>/<candidate id>.py`, candidates.json and compile_status.json.
"""

from __future__ import annotations

import dataclasses
import time

from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.run import (
    PipelineError,
    Run,
    StageRecord,
    candidate,
    candidate_dir,
    candidate_gait_spec,
    say,
)
from maroesl_jax.progress import waiting


@dataclasses.dataclass(frozen=True)
class Proposal(StageRecord):
    """A design stage's record: how many candidates the designer proposed and which of them compiled."""

    proposed: int
    compiled: int
    ids: tuple[str, ...]

    DECODE = dict(ids=tuple)


def propose(run: Run, phase: str, r: int, k: int) -> Proposal:
    """Round r's candidates from the designer, compiled and checked; raises when none compiles."""
    from maroesl_jax.roles import save_candidates
    from maroesl_jax.rewards import RewardCompileError, compile_reward

    with waiting(f"[design] asking the designer for {k} reward candidates"):
        cands = run.designer.propose(run.ctx, k)
    base = candidate_dir(phase, r)
    # Candidate ids are per phase/round so that files never collide across rounds.
    short = {"phase1": "p1", "phase2": "p2", "sds": "sds"}[phase]
    cands = [dataclasses.replace(c, id=f"{short}r{r}-{c.id}") for c in cands]
    status = []
    checked = []
    for c in cands:
        run.rd.write_text(f"{base}/{c.id}.py", c.source)
        error = c.error
        components: list = []
        reference = None
        seconds = {}  # where a candidate's check goes (issue 23: 7-25 s each on a GPU host)
        if error is None:
            try:
                with waiting(
                    f"[design] {c.id}: compiling the reward (sandboxed) and scoring it on kinematic "
                    "reference gaits"
                ):
                    t0 = time.perf_counter()
                    fn = compile_reward(c.source)
                    seconds["compile_s"] = round(time.perf_counter() - t0, 2)
                    components = list(fn.component_names)
                    reference = reference_check(fn, candidate_gait_spec(run, c), run.demo.spec)
                    seconds["reference_s"] = round(time.perf_counter() - t0 - seconds["compile_s"], 2)
            except RewardCompileError as e:
                error = f"compile error: {e}"
        checked.append(dataclasses.replace(c, error=error))
        status.append(
            dict(
                id=c.id,
                ok=error is None,
                error=error,
                components=components,
                origin=c.origin,
                rationale=c.rationale,
                spec=None if c.spec is None else c.spec.to_dict(),
                reference=reference,
                **seconds,
            )
        )
        if reference and reference.get("prefers") not in (None, reference["target"]):
            run.rd.event(
                "reference_warning",
                phase=phase,
                round=r,
                id=c.id,
                prefers=reference["prefers"],
                target=reference["target"],
            )
            say(
                f"[design] warning: {c.id} rewards a kinematic {reference['prefers']} more than the video's "
                f"{reference['target']}; it is trained anyway, the judge decides"
            )
    save_candidates(run.rd.path(f"{base}/candidates.json"), checked)
    run.rd.write_json(f"{base}/compile_status.json", status)
    ok = [s for s in status if s["ok"]]
    run.rd.event("candidates", phase=phase, round=r, proposed=len(status), compiled=len(ok))
    if not ok:
        reasons = "; ".join(f"{s['id']}: {s['error']}" for s in status)[:2000]
        raise PipelineError(
            f"every candidate of {phase} round {r} failed ({reasons}). The sources and errors are in "
            f"{run.rd.root / base}; check the VLM settings (docs/vlm.md) or use --designer offline"
        )
    return Proposal(proposed=len(status), compiled=len(ok), ids=tuple(s["id"] for s in ok))


def reference_check(fn, cand_spec: GaitSpec, video_spec: GaitSpec) -> dict:
    """The candidate's reward per second on kinematic reference gaits, under its own clock and
    command, with the video's gait as the target. Advice for the reader: nothing is dropped."""
    from maroesl_jax.rewards.reference_rewards import reference_returns

    target = dataclasses.replace(cand_spec, name=video_spec.name, offsets=video_spec.offsets)
    try:
        returns = reference_returns(fn, target)
    except Exception as e:  # noqa: BLE001 - a reward that fails here will fail in training too; say so there
        return dict(target=video_spec.name, error=f"{type(e).__name__}: {e}"[:300])
    return dict(
        target=video_spec.name,
        returns={k: round(v, 4) for k, v in returns.items()},
        prefers=max(returns, key=returns.get),
    )


def send_feedback(run: Run, phase: str, r: int, best_id: str, traces_dir: str | None) -> None:
    """Fold the round's verdict (its ranking.json, best candidate `best_id`) into the designer's context
    for the next round."""
    from maroesl_jax.roles import Ranking

    best = candidate(run, phase, r, best_id)
    ranking = Ranking.from_dict(run.rd.read_json(f"{candidate_dir(phase, r)}/ranking.json"))
    traces = run.rd.read_json(f"{traces_dir}/{best.id}.json", {}) if traces_dir else {}
    feedback = ranking.round_feedback(best, traces)
    status = {st["id"]: st for st in run.rd.read_json(f"{candidate_dir(phase, r)}/compile_status.json", [])}
    note = reference_note((status.get(best.id) or {}).get("reference"))
    if note:
        feedback = dataclasses.replace(feedback, feedback=(feedback.feedback + "\n" + note).strip())
    run.ctx = run.ctx.next_round(feedback)


def reference_note(reference: dict | None) -> str:
    """One sentence for the designer when the best reward prefers another kinematic gait."""
    if not reference or not reference.get("returns") or reference.get("prefers") == reference.get("target"):
        return ""
    r = reference["returns"]
    return (
        f"Check on kinematic reference motions: this reward gives {r[reference['prefers']]:.2f}/s to a "
        f"{reference['prefers']} but {r.get(reference['target'], float('nan')):.2f}/s to the target "
        f"{reference['target']}; change the terms that favour the {reference['prefers']}."
    )
