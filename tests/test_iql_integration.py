"""Phase 1 -> 2 -> 3 on the toy env: a PPO dataset, relabeling, vmapped IQL, evaluation and
ranking (with frame grids: the toy env's qpos is a valid Go2 qpos, so the Go2 model replays
it), export, and the PPO warm start acting exactly like the IQL policy. No MJX compile here:
experiments/*.py --tiny run the same loop on the real env."""

import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import ppo_toy_env as toy  # noqa: E402

from maroesl_jax import iql, ppo  # noqa: E402
from maroesl_jax.design.offline_judge import OfflineJudge  # noqa: E402
from maroesl_jax.evaluation.judge_rollouts import EvalConfig, evaluate_policies  # noqa: E402
from maroesl_jax.gait import GaitSpec  # noqa: E402
from maroesl_jax.ppo.networks import make_critic, policy_action  # noqa: E402
from maroesl_jax.ppo.normalizer import normalize  # noqa: E402


def forward_reward(s):
    r = s.base_lin_vel[..., 0] * s.dt
    return r, {"forward": r}


def still_reward(s):
    r = -jnp.sum(s.base_lin_vel[..., :2] ** 2, axis=-1) * s.dt
    return r, {"still": r}


PPO_CFG = ppo.PPOConfig.tiny(
    num_envs=8,
    unroll_length=8,
    num_iterations=4,
    chunk_iters=2,
    checkpoint_every=4,
    dataset=ppo.DatasetConfig(collect=True, every=1),
)
IQL_CFG = iql.IQLConfig.tiny(num_steps=100, chunk_steps=50, termination_penalty=PPO_CFG.termination_penalty)
EVAL_CFG = EvalConfig(
    n_envs=4, episode_s=2.0, warmup_s=0.5, grid_frames=4, grid_cols=2, frame_width=64, frame_height=48
)


@pytest.fixture(scope="module")
def env():
    return toy.make_env()


@pytest.fixture(scope="module")
def phase1(env):
    trainer = ppo.make_train(PPO_CFG, env, [forward_reward], toy)
    return ppo.run(trainer, jax.random.PRNGKey(0), progress=False)


@pytest.fixture(scope="module")
def phase2(phase1, env):
    ds = phase1.dataset
    rewards = iql.relabel_rewards(ds, [forward_reward, still_reward])
    data, stats = iql.make_device_data(ds, rewards, IQL_CFG)
    learner = iql.make_learner(IQL_CFG, toy.obs_size(env), toy.privileged_obs_size(env), toy.ACTION_SIZE)
    result = iql.train(learner, data, jax.random.PRNGKey(1), progress=False)
    return ds, rewards, data, stats, learner, result


def test_relabel_train_and_rank(phase2, env, tmp_path):
    ds, rewards, data, stats, learner, result = phase2
    assert rewards.shape == (2, len(ds))
    np.testing.assert_allclose(rewards[0], ds.reward, rtol=1e-5, atol=1e-7)  # its own reward, reproduced
    assert data.num_candidates == 2 and stats.reward_scale.shape == (2,)
    assert result.history["q_loss"].shape == (2, 2) and result.stopped == []
    policies = [learner.policy(result.states, stats, k) for k in range(2)]
    ev = evaluate_policies(
        policies,
        env,
        jax.random.PRNGKey(2),
        GaitSpec.for_gait("trot"),
        judge=OfflineJudge(),
        candidate_ids=["fwd", "still"],
        cfg=EVAL_CFG,
        env_spec=toy,
        out_dir=str(tmp_path),
    )
    assert sorted(ev.order) == ["fwd", "still"] and ev.ranking.candidate_ids == ("fwd", "still")
    assert [c.rank for c in ev.candidates] != [-1, -1] and sorted(c.rank for c in ev.candidates) == [0, 1]
    for c in ev.candidates:
        assert c.wall_s > 0 and c.rollout_s > 0 and c.episodes >= EVAL_CFG.n_envs and 0 <= c.score <= 100
    # One program rolls out both; one policy padded to two runs that program again, compiling nothing,
    # and measures what it measured beside the other.
    assert all(c.includes_compile for c in ev.candidates)
    alone = evaluate_policies(
        policies[1:],
        env,
        jax.random.PRNGKey(2),
        GaitSpec.for_gait("trot"),
        judge=OfflineJudge(),
        cfg=EVAL_CFG,
        env_spec=toy,
        pad_to=2,
    )
    assert not alone.candidates[0].includes_compile
    assert alone.candidates[0].forward_speed == pytest.approx(ev.candidates[1].forward_speed, abs=1e-5)
    for c in ev.candidates:  # frames for the judge, or a note saying why there are none
        if c.grid_path is None:
            assert any("no frames" in n for n in c.notes), c.notes
        else:
            import cv2

            img = cv2.imread(c.grid_path)
            assert img.shape == (2 * 48, 2 * 64, 3) and img.std() > 5
            assert ev.ranking.metrics[c.index]  # the judge measured it
    # The forward candidate's IQL policy moves forward more than the stand-still one's.
    assert ev.candidates[0].forward_speed > ev.candidates[1].forward_speed
    json.dumps(ev.to_dict())


def test_export_then_ppo_warm_start_acts_identically(phase2, env, tmp_path):
    _, _, _, stats, learner, result = phase2
    path = iql.export_candidate(
        str(tmp_path / "warm"), learner, result.states, stats, 0, metadata={"id": "fwd"}
    )
    warm, meta = iql.load_warm_start(path)
    assert meta["id"] == "fwd" and meta["reward_scale"] == pytest.approx(float(stats.reward_scale[0]))
    IQL_CFG.check_ppo_compatible(PPO_CFG)
    trainer = ppo.make_train(PPO_CFG, env, [forward_reward], toy)
    state = trainer.init(jax.random.PRNGKey(3), warm_start=warm)
    assert bool(state.freeze_obs_norm[0]) and bool(state.freeze_priv_norm[0])

    obs = 2.0 * jax.random.normal(jax.random.PRNGKey(4), (64, trainer.obs_size))
    iql_policy = learner.policy(result.states, stats, 0)
    np.testing.assert_array_equal(
        policy_action(trainer.policy(state, 0), obs), policy_action(iql_policy, obs)
    )
    np.testing.assert_array_equal(
        state.params["actor"]["params"]["log_std"][0], result.states.actor["params"]["log_std"][0]
    )

    # The critic is IQL's V in PPO's reward units.
    priv = jax.random.normal(jax.random.PRNGKey(5), (64, trainer.privileged_obs_size))
    clip = PPO_CFG.network.obs_clip
    v_ppo = make_critic(PPO_CFG.network).apply(
        jax.tree.map(lambda x: x[0], state.params["critic"]),
        normalize(jax.tree.map(lambda x: x[0], state.priv_norm), priv, clip),
    )
    v_iql = learner.nets.v.apply(
        jax.tree.map(lambda x: x[0], result.states.v), normalize(stats.privileged_norm, priv, clip)
    )
    np.testing.assert_allclose(v_ppo, v_iql / stats.reward_scale[0], rtol=1e-5, atol=1e-6)

    # A std floor raises the std only; the mean actions stay the same.
    floored = iql.warm_start_from_iql(learner, result.states, stats, 0, min_std=2.0)
    assert np.all(np.asarray(floored.policy.actor_params["params"]["log_std"]) >= np.log(2.0) - 1e-6)
    np.testing.assert_array_equal(policy_action(floored.policy, obs), policy_action(iql_policy, obs))
    # A cap (one per joint) lowers it only, again with the same mean actions.
    policy_std, with_max_std = iql.policy_std, iql.with_max_std
    before = policy_std(floored.policy)
    cap = np.linspace(0.5, 3.0, before.size)
    capped = with_max_std(floored, cap)
    np.testing.assert_allclose(policy_std(capped.policy), np.minimum(before, cap), rtol=1e-6)
    assert np.any(before > cap) and np.any(before < cap)  # the cap bites on some joints only
    np.testing.assert_array_equal(policy_action(capped.policy, obs), policy_action(iql_policy, obs))
    with pytest.raises(ValueError, match="max_std"):
        with_max_std(floored, 0.0)
    with pytest.raises(FileNotFoundError, match="warm_start.json"):
        iql.load_warm_start(str(tmp_path))


def test_action_spread_tells_copies_from_different_policies(phase1, phase2):
    ds, _, _, stats, learner, result = phase2
    fwd, still = (learner.policy(result.states, stats, k) for k in range(2))
    twins = iql.action_spread([fwd, fwd], ds, n=64)
    assert twins["mean_pairwise"] == 0.0 and twins["same_policy"] and twins["rows"] == 64
    assert "ranking near copies" in iql.spread_note(twins)
    pair = iql.action_spread([fwd, still], ds, n=64)
    assert pair["pairwise"][0][1] == pytest.approx(pair["pairwise"][1][0]) and pair["pairwise"][0][1] > 0.0
    assert pair["pairwise"][0][0] == 0.0 and pair["dataset_spread"] > 0.0
    # A policy far from the data is far from it by this measure too.
    actor = jax.tree.map(lambda x: x + 1.0, fwd.actor_params)
    shifted = iql.action_spread([fwd, fwd.replace(actor_params=actor)], ds, n=64)
    assert shifted["to_dataset"][1] > shifted["to_dataset"][0] and not shifted["same_policy"]
    assert iql.spread_note(shifted) == ""


def test_iql_actors_can_start_as_the_phase1_policy_and_each_moves_by_its_reward(phase1, phase2, env):
    ds, _, data, stats, learner, _ = phase2
    p1 = ppo.make_train(PPO_CFG, env, [forward_reward], toy).policy(phase1.state, 0)
    # The phase-1 policy's normalizer folded into its first layer: the same actions on IQL's.
    actor = iql.actor_for_obs_norm(p1, stats.obs_norm)
    obs = jnp.asarray(np.asarray(ds.obs)[:128])
    folded = p1.replace(actor_params=actor, obs_norm=stats.obs_norm)
    np.testing.assert_allclose(policy_action(folded, obs), policy_action(p1, obs), rtol=1e-4, atol=1e-5)
    # Every learner starts as it; training moves each by its own reward, so they part.
    start = learner.init(jax.random.split(jax.random.PRNGKey(1), 2), actor=actor)
    for k in range(2):
        np.testing.assert_array_equal(
            policy_action(learner.policy(start, stats, k), obs), policy_action(folded, obs)
        )
    res = iql.train(learner, data, jax.random.PRNGKey(1), progress=False, init_actor=actor)
    fwd, still = (policy_action(learner.policy(res.states, stats, k), obs) for k in range(2))
    assert float(jnp.abs(fwd - still).mean()) > 0.0
    assert float(jnp.abs(fwd - policy_action(folded, obs)).mean()) > 0.0
    with pytest.raises(ValueError, match="actor_init"):
        iql.IQLConfig.tiny(actor_init="phase2")
    # run_phase2 refuses a missing start and one of another network before any work.
    from maroesl_jax.pipeline.phase2 import run_phase2

    warm_cfg = dataclasses.replace(IQL_CFG, actor_init="phase1")
    args = (ds, None, env, jax.random.PRNGKey(0), GaitSpec.for_gait("trot"))
    kw = dict(judge=OfflineJudge(), rewards=np.zeros((2, len(ds)), np.float32), cfg=warm_cfg)
    with pytest.raises(ValueError, match="pass init_policy"):
        run_phase2(*args, **kw)
    other = p1.replace(net=dataclasses.replace(p1.net, actor_hidden=(8,)))
    with pytest.raises(ValueError, match="one network"):
        run_phase2(*args, **kw, init_policy=other)
