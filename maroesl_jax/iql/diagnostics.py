"""Is phase 2 choosing between different policies?

All K IQL actors are fit to the same dataset. Where the relabeled rewards barely change the
advantage weights, every actor clones the behaviour policy and the judge ranks K copies of one
gait. Measured (H200, session 5, benchmarks/RESULTS.md): 8 trot candidates, among them a pace's
and a bound's phase offsets and one without velocity tracking, all gave trots whose phase offsets
agreed to 0.01 cycle, and the offline pick was the one without tracking. `action_spread` puts a
number on it: how far the candidates' mean actions are apart on dataset observations, beside the
spread of the dataset's own actions.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from maroesl_jax.ppo.networks import Policy, policy_action

# Below this ratio of candidate spread to dataset spread the ranking compares near copies.
SAME_POLICY_RATIO = 0.1


def _mean_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.linalg.norm(a - b, axis=-1)))


def action_spread(policies: Sequence[Policy], dataset, n: int = 4096, seed: int = 0) -> dict:
    """Mean L2 distances between the policies' mean actions on n dataset observations.

    pairwise [K, K]: candidate vs candidate; mean_pairwise: their off-diagonal mean (0 for K = 1);
    to_dataset [K]: each policy vs the dataset's actions (which include PPO's exploration noise,
    and PPO's action_clip if one was set; the policy means here are not clipped);
    dataset_spread: the dataset actions' mean distance to their own mean; ratio: mean_pairwise /
    dataset_spread; same_policy: ratio < SAME_POLICY_RATIO (K > 1 only).
    """
    if not policies:
        raise ValueError("action_spread needs at least one policy")
    rows = np.random.default_rng(seed).choice(len(dataset), size=min(n, len(dataset)), replace=False)
    obs = np.asarray(dataset.obs)[rows]
    data_actions = np.asarray(dataset.action)[rows]
    actions = np.stack([np.asarray(policy_action(p, obs)) for p in policies])  # [K, n, A]
    k = len(policies)
    pairwise = [[_mean_distance(actions[i], actions[j]) for j in range(k)] for i in range(k)]
    off_diagonal = [pairwise[i][j] for i in range(k) for j in range(k) if i != j]
    mean_pairwise = float(np.mean(off_diagonal)) if off_diagonal else 0.0
    spread = _mean_distance(data_actions, data_actions.mean(axis=0))
    ratio = mean_pairwise / spread if spread > 0 else float("inf")
    return dict(rows=int(len(rows)), pairwise=pairwise, mean_pairwise=mean_pairwise,
                to_dataset=[_mean_distance(a, data_actions) for a in actions], dataset_spread=spread,
                ratio=ratio, same_policy=bool(k > 1 and ratio < SAME_POLICY_RATIO))


def spread_note(spread: dict) -> str:
    """One line for the log when the K policies are near copies, else ''."""
    if not spread.get("same_policy"):
        return ""
    return (f"the {len(spread['pairwise'])} IQL policies act almost alike (mean action distance "
            f"{spread['mean_pairwise']:.3f} against the dataset's spread {spread['dataset_spread']:.3f}): "
            "the judge is ranking near copies, and the ranking says little about the rewards. A more varied "
            "phase-1 dataset (candidates of other gaits or weights) or a higher IQLConfig.beta may let the "
            "rewards tell the policies apart.")
