"""Phase 2's diagnostics on kinematic reference motions (no training): does a reward agree with
the judge on the behaviour a dataset holds?"""

import types

import jax
import numpy as np

from maroesl_jax.rewards.reference_rewards import reference_reward_states, standing_reward_states
from maroesl_jax.gait import GaitSpec
from maroesl_jax.iql.diagnostics import judge_proxy, reward_judge_agreement
from maroesl_jax.rewards import compile_reward, reward_source

COMMAND = (0.6, 0.0, 0.0)


def _dataset():
    """Six 'PPO iterations' of behaviour under a trot task: trots, paces, a stand, a slow trot."""
    parts = [
        reference_reward_states(GaitSpec.for_gait(g, forward_speed=v), command=COMMAND)
        for g, v in (("trot", 0.6), ("trot", 0.45), ("pace", 0.6), ("pace", 0.45), ("trot", 0.2))
    ]
    parts.append(standing_reward_states(GaitSpec.for_gait("trot"), command=COMMAND))
    rs = jax.tree.map(lambda *x: np.concatenate([np.asarray(a) for a in x]), *parts)
    n = [int(np.shape(p.gait_phase)[0]) for p in parts]
    iteration = np.concatenate([np.full(k, i) for i, k in enumerate(n)])
    zeros = np.zeros(sum(n), np.int32)
    return types.SimpleNamespace(
        reward_state=rs,
        iteration=iteration,
        candidate_id=zeros,
        source_id=zeros,
        terminated=np.zeros(sum(n), np.float32),
    )


def test_judge_proxy_scores_the_demo_gait_above_other_motion():
    ds = _dataset()
    proxy = judge_proxy(ds, GaitSpec.for_gait("trot"), ds.iteration, 6)
    trot, trot_slow, pace, _, slow, stand = proxy["total"]
    assert proxy["gait"][0] > 0.8 and proxy["gait"][2] < 0.6 and proxy["gait"][5] < 0.1, proxy["gait"]
    assert trot > max(pace, stand, slow) and trot >= trot_slow and proxy["fall_rate"].max() == 0.0


def test_the_demo_gaits_reward_agrees_with_the_judge_and_a_wrong_gaits_does_not():
    ds = _dataset()
    trot, pace = (GaitSpec.for_gait(g) for g in ("trot", "pace"))
    rewards = np.stack(
        [
            np.asarray(compile_reward(reward_source(s), isolate=False)(ds.reward_state)[0])
            for s in (trot, pace)
        ]
    )
    out = reward_judge_agreement(ds, rewards, trot, ["trot", "pace"])
    assert out["groups"] == 6
    assert out["rho"]["trot"] > 0.5 and out["rho"]["trot"] > out["rho"]["pace"] + 0.5, out
    few = reward_judge_agreement(
        types.SimpleNamespace(**{**vars(ds), "iteration": np.zeros_like(ds.iteration)}),
        rewards,
        trot,
        ["trot", "pace"],
    )
    assert few["rho"] == {"trot": None, "pace": None} and "fewer than 3" in few["note"]


def test_group_ids_match_unique_rows():
    from maroesl_jax.iql.diagnostics import group_ids

    rng = np.random.default_rng(3)
    cols = [rng.integers(0, 3, 500), rng.integers(0, 5, 500), rng.integers(0, 40, 500)]
    want = np.unique(np.stack(cols, 1), axis=0, return_inverse=True)[1].reshape(-1)
    np.testing.assert_array_equal(group_ids(*cols), want)
    cols[0] = cols[0] - 1  # negative ids take the slow path, same answer
    want = np.unique(np.stack(cols, 1), axis=0, return_inverse=True)[1].reshape(-1)
    np.testing.assert_array_equal(group_ids(*cols), want)
