"""Reading VLM replies: reward code, an optional gait block, and the judge's scores.

Replies come from many models and servers, so parsing is forgiving about form and strict
about content: code may sit in a ```python fence, an unlabelled fence, an unclosed fence
(cut-off reply) or bare text; reasoning models' <think> sections are dropped first. A
judge reply must give exactly one finite 0-100 score per rollout, or it is rejected with
the reason, so the caller can fall back to the offline judge.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from typing import Any, Sequence

from maroesl_jax.gait import GAIT_OFFSETS, GaitSpec, canonical_gait

_THINK_RE = re.compile(r"<think>.*?(</think>|$)", re.S | re.I)
_FENCE_RE = re.compile(r"```[ \t]*([A-Za-z0-9_+.-]*)[^\n]*\n(.*?)```", re.S)
_OPEN_FENCE_RE = re.compile(r"```[ \t]*(?:python|py|python3)?[^\n]*\n(.*)$", re.S | re.I)
_CODE_START_RE = re.compile(r"^(?:def |import |from \S+ import |@)", re.M)
_PY_LANGS = {"python", "py", "python3", ""}


def strip_thinking(text: str) -> str:
    return _THINK_RE.sub("", text or "")


def fenced_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every closed ``` fence, in order."""
    return [(m.group(1).lower(), m.group(2)) for m in _FENCE_RE.finditer(text)]


def extract_code(reply: str) -> str | None:
    """The reward code in a reply, or None when there is none."""
    text = strip_thinking(reply)
    if not text.strip():
        return None
    blocks = fenced_blocks(text)
    for want_lang in (True, False):
        for lang, body in blocks:
            if (lang in _PY_LANGS or not want_lang) and "def " in body and lang != "json":
                return body.strip("\n").rstrip() + "\n"
    if not blocks:
        m = _OPEN_FENCE_RE.search(text)  # a reply cut off before its closing fence
        if m and "def " in m.group(1):
            return m.group(1).strip("\n").rstrip() + "\n"
    m = _CODE_START_RE.search(text)
    if m and "def " in text[m.start() :]:
        return text[m.start() :].strip("\n").rstrip() + "\n"
    return None


def extract_rationale(reply: str, limit: int = 1500) -> str:
    """The prose around the code: what the model says it did."""
    text = _FENCE_RE.sub(" ", strip_thinking(reply))
    text = re.sub(r"\s+", " ", text).strip()
    return text[:limit]


def _json_objects(text: str) -> list[Any]:
    """Every JSON value found in fences first, then any balanced {...} in the text."""
    found: list[Any] = []
    for lang, body in fenced_blocks(text):
        if lang in ("json", "", "javascript", "js"):
            try:
                found.append(json.loads(body))
            except json.JSONDecodeError:
                pass
    decoder = json.JSONDecoder()
    i = 0
    while (i := text.find("{", i)) != -1:
        try:
            obj, end = decoder.raw_decode(text, i)
        except json.JSONDecodeError:
            i += 1
            continue
        found.append(obj)
        i = end
    return found


def extract_gait_spec(reply: str, base: GaitSpec | None = None) -> GaitSpec | None:
    """A GaitSpec from a ```json block with gait/stride_hz/duty/offsets keys, else None.

    Missing fields come from `base` (the video's estimate) or the named gait's defaults;
    an invalid block is ignored rather than failing the candidate, since the code is what counts.
    """
    for obj in _json_objects(strip_thinking(reply)):
        if not isinstance(obj, dict):
            continue
        obj = obj.get("gait_spec", obj)
        if not isinstance(obj, dict) or not ({"stride_hz", "duty", "offsets", "gait"} & set(obj)):
            continue
        try:
            name = obj.get("gait") or obj.get("name")
            try:
                gait = canonical_gait(str(name)) if name else None
            except ValueError:
                gait = None
            start = base if base is not None else (GaitSpec.for_gait(gait) if gait else GaitSpec())
            fields = start.to_dict()
            if gait and "offsets" not in obj:
                fields["name"], fields["offsets"] = gait, GAIT_OFFSETS[gait]
            for key in ("stride_hz", "duty", "forward_speed", "base_height", "foot_clearance"):
                if key in obj:
                    fields[key] = float(obj[key])
            if "offsets" in obj:
                fields["offsets"] = tuple(float(o) for o in obj["offsets"])
                fields["name"] = _name_for_offsets(fields["offsets"], fields["name"])
            return GaitSpec.from_dict(fields)
        except (TypeError, ValueError):
            continue
    return None


def _name_for_offsets(offsets: Sequence[float], fallback: str) -> str:
    rel = tuple((o - offsets[0]) % 1.0 for o in offsets)
    for name, ref in GAIT_OFFSETS.items():
        if all(min(abs(a - b), 1 - abs(a - b)) < 0.05 for a, b in zip(rel, ref)):
            return name
    return "free" if fallback not in GAIT_OFFSETS else fallback


# --------------------------------------------------------------------------- judge
class JudgeReplyError(ValueError):
    """The judge's reply cannot be turned into one score per rollout."""


@dataclasses.dataclass(frozen=True)
class JudgeVerdict:
    scores: tuple[float, ...]
    sub_scores: tuple[dict[str, float], ...]
    reasons: tuple[str, ...]
    feedback: str


_SUB_KEYS = {
    "gait": ("gait_pattern", "gait", "pattern"),
    "stability": ("stability", "torso_stability", "stable"),
    "similarity": ("similarity", "overall_similarity", "motion_similarity"),
}


def _score(v: Any, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise JudgeReplyError(f"{what} is not a number: {v!r}") from None
    if not math.isfinite(x) or not 0.0 <= x <= 100.0:
        raise JudgeReplyError(f"{what} must be in 0-100, got {v!r}")
    return x


def parse_judge_reply(reply: str, candidate_ids: Sequence[str]) -> JudgeVerdict:
    """Scores in candidate_ids order from a JSON verdict (or an SDS-style --total_score--[...] list)."""
    text = strip_thinking(reply)
    n = len(candidate_ids)
    if not text.strip():
        raise JudgeReplyError("the judge's reply is empty")
    for obj in reversed(_json_objects(text)):  # the last verdict wins, as in SDS
        if isinstance(obj, dict) and isinstance(obj.get("candidates"), list):
            return _verdict_from_json(obj, candidate_ids)
    m = list(re.finditer(r"--total_score--\s*\[([^\]]*)\]", text))
    if m:
        items = [s for s in re.split(r"[,\s]+", m[-1].group(1).strip()) if s]
        if len(items) != n:
            raise JudgeReplyError(f"the judge gave {len(items)} scores for {n} rollouts")
        scores = tuple(_score(s, f"score {i}") for i, s in enumerate(items))
        return JudgeVerdict(scores, tuple({} for _ in scores), tuple("" for _ in scores), "")
    raise JudgeReplyError(
        "no verdict found: expected a JSON object with a 'candidates' list (or a --total_score--[...] line)"
    )


def _norm_id(v: Any) -> str:
    """'Candidate r00-c01', ' r00-c01 ' and 'r00-c01' are the same id."""
    return re.sub(r"^\s*candidate\s*", "", str(v), flags=re.I).strip()


def _verdict_from_json(obj: dict, candidate_ids: Sequence[str]) -> JudgeVerdict:
    entries = obj["candidates"]
    n = len(candidate_ids)
    if len(entries) != n:
        raise JudgeReplyError(f"the judge gave {len(entries)} scores for {n} rollouts")
    by_id: dict[str, dict] = {}
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise JudgeReplyError(f"candidate entry {i} is not an object: {e!r}")
        by_id[_norm_id(e.get("id", ""))] = e
    if set(by_id) == set(candidate_ids):
        ordered = [by_id[c] for c in candidate_ids]
    elif len(by_id) == 1 and "" in by_id:
        ordered = list(entries)  # no ids given: trust the order we asked in
    else:
        raise JudgeReplyError(f"the judge's candidate ids {sorted(by_id)} do not match {list(candidate_ids)}")
    scores, subs, reasons = [], [], []
    for cid, e in zip(candidate_ids, ordered):
        sub = {}
        for key, aliases in _SUB_KEYS.items():
            for a in aliases:
                if a in e:
                    sub[key] = _score(e[a], f"{cid}.{a}")
                    break
        if "total" in e or "score" in e:
            total = _score(e.get("total", e.get("score")), f"{cid}.total")
        elif len(sub) == 3:
            total = 0.4 * sub["gait"] + 0.2 * sub["stability"] + 0.4 * sub["similarity"]
        else:
            raise JudgeReplyError(f"candidate {cid} has no total score")
        scores.append(total)
        subs.append(sub)
        reasons.append(str(e.get("reason", e.get("reasons", "")))[:2000])
    return JudgeVerdict(tuple(scores), tuple(subs), tuple(reasons), str(obj.get("feedback", ""))[:4000])
