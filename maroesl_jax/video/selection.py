"""Which frames a VLM sees: motion-aware selection (MA-ROESL) and the uniform baseline (SDS).

Motion-aware: keep the K frames of highest motion score, no two closer than a minimum
spacing (so one burst of motion cannot take every slot), then fill uniformly wherever the
chosen frames leave a gap longer than a set fraction of the clip, so the VLM still sees the
whole clip. Every chosen frame carries the reason it was chosen.

A periodic gait adds a trap the paper's rule falls into: with one stride per K-th of the
clip, the K highest scores are the same moment of K strides (say, every front-leg swing) and
the VLM never sees the rear legs swing. Given per-frame motion-pattern features (the flow
inside the subject's box, see analysis.motion_pattern_features), picks are made greedily by
score minus `diversity` times the best cosine similarity to the frames already picked
(maximal marginal relevance). diversity=0 is the paper's plain top-K.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

SDS_NUM_FRAMES = 64  # SDS feeds the VLM 64 uniformly sampled frames

REASON_MOTION = "motion"  # among the top scores (after the spacing rule)
REASON_GAP_FILL = "gap_fill"  # inserted to cover a long stretch without motion picks


@dataclasses.dataclass(frozen=True)
class SelectionConfig:
    """min_spacing: minimum distance between two motion picks, as a fraction of the uniform
    interval n / K (0.5: picks may be twice as dense as uniform sampling, not more).
    max_gap: longest allowed stretch without a chosen frame, as a fraction of the clip; it is
    never set below 1.5 uniform intervals (a stricter rule would just be uniform sampling).
    """

    min_spacing: float = 0.5
    max_gap: float = 0.2
    diversity: float = 0.5

    def __post_init__(self):
        if not 0.0 <= self.min_spacing <= 1.0:
            raise ValueError(f"SelectionConfig.min_spacing must be in [0, 1], got {self.min_spacing}")
        if not 0.0 < self.max_gap <= 1.0:
            raise ValueError(f"SelectionConfig.max_gap must be in (0, 1], got {self.max_gap}")
        if self.diversity < 0.0:
            raise ValueError(f"SelectionConfig.diversity must be >= 0, got {self.diversity}")


@dataclasses.dataclass(frozen=True)
class FrameSelection:
    indices: np.ndarray  # [K] sorted frame indices
    scores: np.ndarray  # [K] their motion scores
    reasons: tuple[str, ...]  # [K] REASON_MOTION or REASON_GAP_FILL


def frame_scores_from_pairs(pair_scores: np.ndarray) -> np.ndarray:
    """Per-frame score from per-pair sigma_k: the mean of the pairs a frame belongs to."""
    p = np.asarray(pair_scores, dtype=np.float64)
    if p.size == 0:
        raise ValueError("need at least one frame pair")
    s = np.empty(len(p) + 1)
    s[0], s[-1] = p[0], p[-1]
    s[1:-1] = 0.5 * (p[:-1] + p[1:])
    return s


def uniform_indices(n_frames: int, k: int) -> np.ndarray:
    """K frames at the centres of K equal segments (the uniform baseline)."""
    _check(n_frames, k)
    return np.unique(np.minimum(((np.arange(k) + 0.5) * n_frames / k).astype(int), n_frames - 1))


def _check(n: int, k: int) -> None:
    if n < 1:
        raise ValueError(f"need at least one frame, got {n}")
    if k < 1:
        raise ValueError(f"need K >= 1 frames to select, got {k}")
    if k > n:
        raise ValueError(f"cannot select K={k} frames from a clip of {n} frames; use --k {n} or less")


def _gap_fills(chosen: list[int], n: int, max_gap: int) -> list[int]:
    """Frames spread evenly through every stretch longer than max_gap (clip ends included)."""
    anchors = sorted(chosen)
    fills = []
    edges = (
        [(0, anchors[0], True)]
        + [(a, b, False) for a, b in zip(anchors, anchors[1:])]
        + [(anchors[-1], n - 1, True)]
    )
    for a, b, is_edge in edges:
        length = b - a
        if length <= max_gap:
            continue
        m = math.ceil(length / max_gap) - 1
        if is_edge and m == 0:
            m = 1
        pos = np.linspace(a, b, m + 2)[1:-1]
        fills.extend(int(round(p)) for p in pos)
    return sorted(set(fills) - set(chosen))


def select_motion_frames(
    frame_scores: np.ndarray,
    k: int,
    config: SelectionConfig = SelectionConfig(),
    features: np.ndarray | None = None,
) -> FrameSelection:
    """The paper's motion-aware selection with spacing, gap filling and (with `features`
    [n, d] per frame) a redundancy penalty between similar motion patterns. See module doc."""
    scores = np.asarray(frame_scores, dtype=np.float64)
    n = len(scores)
    _check(n, k)
    if not np.all(np.isfinite(scores)):
        raise ValueError("motion scores contain NaN or inf")
    spacing = max(1, int(config.min_spacing * n / k))
    max_gap = max(int(math.ceil(config.max_gap * n)), int(math.ceil(1.5 * n / k)))
    order = np.argsort(-scores, kind="stable")
    rel = scores / (scores.max() if scores.max() > 0 else 1.0)
    feats = None
    if features is not None and config.diversity > 0:
        f = np.asarray(features, dtype=np.float64).reshape(n, -1)
        feats = f / (np.linalg.norm(f, axis=1, keepdims=True) + 1e-9)

    def greedy(limit: int, taken: list[int], forbid: set[int]) -> list[int]:
        picked = list(taken)
        allowed = np.ones(n, bool)
        for j in picked:
            allowed[max(0, j - spacing + 1) : j + spacing] = False
        allowed[list(forbid)] = False
        redundancy = np.zeros(n)
        if feats is not None and picked:
            redundancy = np.max(feats @ feats[picked].T, axis=1)
        while len(picked) < limit and allowed.any():
            if feats is None:
                i = next(int(c) for c in order if allowed[c])
            else:
                gain = np.where(allowed, rel - config.diversity * redundancy, -np.inf)
                i = int(np.argmax(gain))
            picked.append(i)
            allowed[max(0, i - spacing + 1) : i + spacing] = False
            if feats is not None:
                redundancy = np.maximum(redundancy, feats @ feats[i])
        return picked

    # Only frames with more motion than the clip's median compete as motion picks; slots they
    # leave free go to uniform fills of the largest gaps (a clip of constant motion degrades
    # gracefully to uniform sampling instead of picking arbitrary near-ties).
    low = set(np.flatnonzero(scores <= np.median(scores)).tolist()) if np.ptp(scores) > 0 else set()
    motion = greedy(k, [], low)
    dropped: set[int] = set(low)
    fills = _gap_fills(motion, n, max_gap)
    while motion and len(motion) + len(fills) > k:
        weakest = min(motion, key=lambda i: scores[i])
        motion.remove(weakest)
        dropped.add(weakest)
        fills = _gap_fills(motion, n, max_gap) if motion else []
    if not motion:  # K too small for both: fall back to the single best frame plus fills
        motion = [int(order[0])]
        fills = _gap_fills(motion, n, max_gap)[: k - 1]
    if len(motion) + len(fills) < k:
        motion = greedy(k - len(fills), motion, dropped | set(fills))
    chosen = {i: REASON_MOTION for i in motion}
    for i in fills:
        chosen.setdefault(i, REASON_GAP_FILL)
    # Still short (few frames above the median, or spacing on tiny clips): fill the gaps.
    _split_largest_gaps(chosen, n, k)
    idx = np.array(sorted(chosen)[:k])
    return FrameSelection(indices=idx, scores=scores[idx], reasons=tuple(chosen[i] for i in idx))


def _split_largest_gaps(chosen: dict, n: int, k: int) -> None:
    """Add gap fills to `chosen` {frame: reason} in the middle of the largest remaining gap, clip
    ends included, until it holds k frames (or no gap is left)."""
    while len(chosen) < k:
        anchors = sorted(chosen)
        spans = (
            [(anchors[0], -1, anchors[0])]
            + [(b - a, a, b) for a, b in zip(anchors, anchors[1:])]
            + [(n - 1 - anchors[-1], anchors[-1], n)]
        )
        length, a, b = max(spans)
        if length < 1:
            break
        mid = min(n - 1, max(0, (a + b) // 2))
        if mid in chosen:
            mid = next(i for i in range(n) if i not in chosen)
        chosen[mid] = REASON_GAP_FILL
