"""Is phase 2 choosing between different policies, and do the rewards agree with the judge?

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
from maroesl_jax.ranks import spearman_rho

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
    return dict(
        rows=int(len(rows)),
        pairwise=pairwise,
        mean_pairwise=mean_pairwise,
        to_dataset=[_mean_distance(a, data_actions) for a in actions],
        dataset_spread=spread,
        ratio=ratio,
        same_policy=bool(k > 1 and ratio < SAME_POLICY_RATIO),
    )


def spread_note(spread: dict) -> str:
    """One line for the log when the K policies are near copies, else ''."""
    if not spread.get("same_policy"):
        return ""
    return (
        f"the {len(spread['pairwise'])} IQL policies act almost alike (mean action distance "
        f"{spread['mean_pairwise']:.3f} against the dataset's spread {spread['dataset_spread']:.3f}): "
        "the judge is ranking near copies, and the ranking says little about the rewards. A more varied "
        "phase-1 dataset lets the rewards tell the policies apart (measured: phase-1 runs of other gaits "
        "raised the offline/online rank agreement from 0.14 to 0.57; a higher IQLConfig.beta did not); "
        "reward_agreement in phase2.json ranks the rewards without IQL."
    )


# --- does each candidate reward prefer what the judge prefers, on the behaviour already seen? ------

SHIFTS = 20  # global clock shifts tried when matching contacts to the demo's pattern
EPISODE_S = 10.0  # s, the phase-2 evaluation's episode: what "fall rate" is counted per


def _group_mean(values, group: np.ndarray, count: np.ndarray) -> np.ndarray:
    return (
        np.bincount(group, weights=np.asarray(values, np.float64).reshape(-1), minlength=len(count)) / count
    )


def _group_counts(group: np.ndarray, n_groups: int) -> np.ndarray:
    return np.maximum(np.bincount(group, minlength=n_groups), 1)


def judge_proxy(dataset, spec, group: np.ndarray, n_groups: int) -> dict[str, np.ndarray]:
    """Per group of transitions, a judge-like score in [0, 1] from the stored RewardStates.

    gait: agreement of the foot contacts with the demo spec's stance pattern on the env clock,
    at the best global clock shift (a trot half a cycle off the clock is still a trot), mapped so
    that chance (0.5) is 0; speed: exp(-((v - v_cmd) / tol)^2), tol = max(0.25, v_cmd / 2), as the
    offline judge; fall_rate: falls per 10 s of env time (the phase-2 evaluation's episode).
    total = (0.6 gait + 0.4 speed) x (1 - 0.9 min(1, fall_rate)), the judge's weights and fall gate
    folded onto what a short segment of behaviour shows.
    """
    rs = dataset.reward_state
    phase = np.asarray(rs.gait_phase, np.float64).reshape(-1)
    contact = np.asarray(rs.foot_contact).astype(bool)
    offsets, duty = np.asarray(spec.offsets, np.float64), float(spec.duty)
    count = _group_counts(group, n_groups)
    agree = np.zeros((SHIFTS, n_groups))
    for i in range(SHIFTS):
        desired = np.mod(phase[:, None] + offsets[None, :] + i / SHIFTS, 1.0) < duty
        agree[i] = _group_mean((desired == contact).mean(axis=1), group, count)
    gait = np.clip((agree.max(axis=0) - 0.5) / 0.5, 0.0, 1.0)
    v = _group_mean(np.asarray(rs.base_lin_vel)[:, 0], group, count)
    v_cmd = _group_mean(np.asarray(rs.command)[:, 0], group, count)
    tol = np.maximum(0.25, 0.5 * np.abs(v_cmd))
    speed = np.exp(-(((v - v_cmd) / tol) ** 2))
    # falls per EPISODE_S of env time = mean termination per row x rows per episode
    fall_rate = _group_mean(dataset.terminated, group, count) / np.maximum(
        _group_mean(rs.dt, group, count) / EPISODE_S, 1e-9
    )
    total = (0.6 * gait + 0.4 * speed) * (1.0 - 0.9 * np.minimum(fall_rate, 1.0))
    return dict(gait=gait, speed=speed, fall_rate=fall_rate, total=total)


def group_ids(*columns: np.ndarray) -> np.ndarray:
    """Dense ids [N] of the distinct rows of the integer columns, in lexicographic order (the `group`
    that `judge_proxy` takes).

    One int64 key per row (mixed radix) instead of np.unique(axis=0), which sorts rows as
    structured records: 1.2 s vs a few tens of ms on 1M rows (2-core CPU)."""
    cols = [np.asarray(c, np.int64).reshape(-1) for c in columns]
    radices = [int(c.max()) + 1 if c.size else 1 for c in cols]
    if any(c.size and c.min() < 0 for c in cols) or np.prod(radices, dtype=float) >= 2.0**62:
        return np.unique(np.stack(cols, 1), axis=0, return_inverse=True)[1].reshape(-1)
    key = np.zeros_like(cols[0])
    for c, radix in zip(cols, radices):
        key = key * radix + c
    return np.unique(key, return_inverse=True)[1].reshape(-1)


def reward_judge_agreement(dataset, rewards: np.ndarray, spec, candidate_ids: Sequence[str]) -> dict:
    """Spearman's rho, per candidate, between its mean relabeled reward and `judge_proxy` over
    groups of the dataset (one group per phase-1 run, candidate and PPO iteration, so the groups
    span early clumsy and late skilled behaviour).

    A reward that pays most where the judge's numbers are best scores near 1; one that pays for
    another gait or ignores the speed scores lower. It needs no training, and it measures the
    rewards on the data phase 2 has, not on behaviour the data does not hold.
    """
    group = group_ids(
        np.asarray(dataset.source_id), np.asarray(dataset.candidate_id), np.asarray(dataset.iteration)
    )
    n_groups = int(group.max()) + 1 if group.size else 0
    rewards = np.asarray(rewards, np.float64).reshape(len(candidate_ids), -1)
    if n_groups < 3:
        return dict(
            groups=n_groups,
            rho={c: None for c in candidate_ids},
            note="fewer than 3 groups of transitions: no agreement measured",
        )
    total = judge_proxy(dataset, spec, group, n_groups)["total"]
    count = _group_counts(group, n_groups)
    rho = {}
    for cid, r in zip(candidate_ids, rewards):
        value = spearman_rho(_group_mean(r, group, count), total)
        rho[str(cid)] = None if not np.isfinite(value) else float(value)
    return dict(groups=n_groups, rho=rho, proxy_range=[float(total.min()), float(total.max())])
