"""Comparing two scorings of the same candidates: tie-averaged ranks, Spearman's rho, top-1 agreement.

    rank_agreement(["a", "b", "c"], offline=[3, 1, 2], online=[2.5, 0.0, 3.0])
    # {"spearman_rho": 0.5, "top1_agrees": False, "regret": 0.5, ...}

Plain NumPy, no robot and no learning: the IQL diagnostics (rewards vs the judge on the
dataset) and the offline-vs-online experiment use the same statistics.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def rankdata(x: Sequence[float]) -> np.ndarray:
    """Ranks 1..n of x (ascending), ties sharing their mean rank."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=np.float64)
    sx = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sx[j + 1] == sx[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def spearman_rho(a: Sequence[float], b: Sequence[float]) -> float:
    """Spearman's rank correlation (Pearson correlation of tie-averaged ranks); nan if a side is constant."""
    if len(a) != len(b) or len(a) < 2:
        raise ValueError(
            f"spearman_rho needs two score lists of equal length >= 2, got {len(a)} and {len(b)}"
        )
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float(np.sum(ra**2) * np.sum(rb**2)))
    return float(np.sum(ra * rb) / den) if den > 0 else math.nan


def rank_agreement(ids: Sequence[str], offline: Sequence[float], online: Sequence[float]) -> dict:
    """How well offline scores predict online ones: Spearman's rho, top-1 agreement, regret.

    top1_agrees: the offline pick is among the online best (ties count). regret: online best
    score minus the online score of the offline pick (0 when they agree).
    """
    offline, online = np.asarray(offline, dtype=np.float64), np.asarray(online, dtype=np.float64)
    if not (len(ids) == len(offline) == len(online)):
        raise ValueError("rank_agreement needs one offline and one online score per id")
    pick = int(np.argmax(offline))
    best = float(online.max())
    online_best = [str(ids[i]) for i in np.flatnonzero(online == best)]
    return dict(
        spearman_rho=spearman_rho(offline, online),
        top1_agrees=str(ids[pick]) in online_best,
        offline_top1=str(ids[pick]),
        online_top1=online_best,
        regret=best - float(online[pick]),
        offline_order=[str(ids[i]) for i in np.argsort(-offline, kind="mergesort")],
        online_order=[str(ids[i]) for i in np.argsort(-online, kind="mergesort")],
    )
