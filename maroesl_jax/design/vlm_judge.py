"""The VLM as judge: demo grid, rollout grids and contact plots in, one score per rollout out.

The offline judge always runs first: its numbers go into the prompt (falls, speed, measured
gait), into the ranking's `metrics`, and it is the verdict when the VLM's reply cannot be
used (wrong number of scores, no verdict, request failed). Why a round fell back is logged,
kept in `Ranking.fallback_reason` and written next to the exchange in `<run_dir>/vlm/`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Sequence

import cv2
import numpy as np

from maroesl_jax.design import prompts
from maroesl_jax.design.parsing import JudgeReplyError, parse_judge_reply
from maroesl_jax.design.vlm_client import ImagePart, Message, VLMClient, VLMError, load_image_bgr
from maroesl_jax.design.vlm_designer import FATAL_ERRORS
from maroesl_jax.roles import DemoReference, Judge, Ranking, RolloutSummary, atomic_write_json

log = logging.getLogger(__name__)


def contact_plot(
    contacts: np.ndarray, dt: float, window: tuple[float, float] = (1 / 3, 2 / 3), max_seconds: float = 4.0
) -> np.ndarray:
    """BGR contact-pattern image of a rollout (rows FL, FR, RL, RR; the reward issue's plot).

    Shows the `window` fraction of the rollout, as SDS shows the middle third, capped at
    `max_seconds` so the strides stay readable.
    """
    from maroesl_jax.rewards.plots import plot_contact_pattern

    T = np.asarray(contacts).shape[0]
    start = int(T * window[0])
    duration = min(max(1, int(T * (window[1] - window[0]))) * dt, max_seconds)
    return plot_contact_pattern(contacts, dt, start_s=start * dt, duration_s=duration, width=800)


def _measurement_line(cid: str, r: RolloutSummary, m: dict) -> str:
    def num(key, fmt):
        v = m.get(key)
        return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    return (
        f"- {cid}: falls {r.falls}/{r.episodes} episodes; forward speed {r.forward_speed:.2f} m/s; "
        f"stride {num('stride_hz', '.2f')} Hz; duty {num('duty', '.2f')}; "
        f"base height {num('height_mean', '.3f')} m (std {num('height_std', '.3f')}); "
        f"roll std {num('roll_std', '.3f')} rad; pitch std {num('pitch_std', '.3f')} rad"
    )


def tile_labelled(images: Sequence[np.ndarray], labels: Sequence[str]) -> np.ndarray:
    """Stack BGR images vertically, each under a caption bar; widths are padded to the widest."""
    width = max(im.shape[1] for im in images)
    rows = []
    for im, label in zip(images, labels):
        bar = np.full((28, width, 3), 255, np.uint8)
        cv2.putText(bar, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        pad = np.full((im.shape[0], width - im.shape[1], 3), 255, np.uint8)
        rows += [bar, np.concatenate([im, pad], axis=1)]
    return np.concatenate(rows, axis=0)


def judge_messages(
    demo: DemoReference, rollouts: Sequence[RolloutSummary], metrics: Sequence[dict], tile_plots: bool = False
) -> list[Message]:
    p = prompts.load_prompt("judge")
    ids = [r.candidate_id for r in rollouts]
    system = p.render(
        "system",
        gait_description=prompts.describe_gait(demo.spec, demo.gait_confidence),
        task_description=demo.description or "",
        candidate_ids=", ".join(ids),
    )
    messages = [Message.text("system", system)]
    if demo.grid is not None:
        messages.append(Message("user", (p.render("demo"), ImagePart(demo.grid))))
    footage: list[str | ImagePart] = [p.render("rollouts")]
    for r in rollouts:
        footage.append(
            ImagePart(r.grid, f"Candidate {r.candidate_id}:")
            if r.grid is not None
            else f"Candidate {r.candidate_id}: no footage was rendered."
        )
    messages.append(Message("user", tuple(footage)))
    plots: list[str | ImagePart] = [p.render("plots")]
    images = [
        r.contact_plot if r.contact_plot is not None else contact_plot(r.contacts, r.dt) for r in rollouts
    ]
    if tile_plots:  # one image for all plots: local servers often cap the images per request
        plots.append(
            ImagePart(tile_labelled([load_image_bgr(im) for im in images], [f"Candidate {i}" for i in ids]))
        )
    else:
        plots += [ImagePart(im, f"Candidate {r.candidate_id}:") for r, im in zip(rollouts, images)]
    messages.append(Message("user", tuple(plots)))
    lines = "\n".join(_measurement_line(r.candidate_id, r, dict(m)) for r, m in zip(rollouts, metrics))
    messages.append(Message.text("user", p.render("measurements", measurements=lines)))
    return messages


@dataclasses.dataclass
class VLMJudge:
    """Judge backed by a VLMClient, with `offline` as both the measurer and the fallback.

    Auth, unknown-model and replay-miss errors raise (the configuration is wrong); every other
    failure (transport after retries, a reply without one valid score per rollout) falls back.
    """

    client: VLMClient
    offline: Judge
    tile_plots: bool = False  # all contact plots in one image (servers with few images per request)

    def rank(self, demo: DemoReference, rollouts: Sequence[RolloutSummary]) -> Ranking:
        if not rollouts:
            raise ValueError("the judge needs at least one rollout")
        measured = self.offline.rank(demo, rollouts)
        ids = [r.candidate_id for r in rollouts]
        if len(set(ids)) != len(ids):
            raise ValueError(f"rollout candidate ids must be unique, got {ids}")
        messages = judge_messages(demo, rollouts, measured.metrics or [{} for _ in rollouts], self.tile_plots)
        try:
            result = self.client.chat(messages, n=1, tag="judge")
        except FATAL_ERRORS:
            raise
        except VLMError as e:
            return self._fall_back(measured, f"VLM judge request failed: {e}", e.seq)
        try:
            verdict = parse_judge_reply(result.texts[0], ids)
        except JudgeReplyError as e:
            return self._fall_back(measured, f"VLM judge reply unusable: {e}", result.seqs[-1])
        best = max(range(len(ids)), key=lambda i: (verdict.scores[i], -i))
        feedback_by_id = {cid: reason for cid, reason in zip(ids, verdict.reasons)}
        feedback_by_id[ids[best]] = "\n".join(x for x in (verdict.feedback, verdict.reasons[best]) if x)
        return Ranking(
            candidate_ids=tuple(ids),
            scores=verdict.scores,
            reasons=verdict.reasons,
            feedback=feedback_by_id[ids[best]],
            sub_scores=verdict.sub_scores,
            feedback_by_id=feedback_by_id,
            metrics=measured.metrics,
            judge="vlm",
        )

    def _fall_back(self, measured: Ranking, reason: str, seq: int | None) -> Ranking:
        log.warning("%s; this round is ranked by the offline judge", reason)
        note_seq = seq if seq is not None else self.client.log.next_seq()
        atomic_write_json(
            self.client.log.path(note_seq, "judge", "fallback"),
            {"reason": reason, "ranking": measured.to_dict()},
        )
        return dataclasses.replace(measured, judge="offline-fallback", fallback_reason=reason)
