"""PPO behaviour on the toy point-mass env: learning, population, determinism, warm start,
resume, dataset collection and NaN handling. Compiled programs are shared per module."""

import contextlib
import dataclasses
import io
import json
import os
import shutil
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import ppo_toy_env as toy  # noqa: E402

from maroesl_jax import ppo  # noqa: E402
from maroesl_jax.evaluation.final_eval import evaluate  # noqa: E402
from maroesl_jax.gait import GaitSpec  # noqa: E402
from maroesl_jax.ppo.logging import read_metrics  # noqa: E402


def forward_reward(s):
    r = s.base_lin_vel[..., 0] * s.dt
    return r, {"forward": r}


def still_reward(s):
    r = -jnp.sum(s.base_lin_vel[..., :2] ** 2, axis=-1) * s.dt
    return r, {"still": r}


def backward_reward(s):
    r = -s.base_lin_vel[..., 0] * s.dt
    return r, {"backward": r}


def nan_reward(s):
    r = jnp.log(-jnp.abs(s.base_height) - 1.0)  # always NaN
    return r, {"broken": r}


CFG = ppo.PPOConfig.tiny(
    num_envs=16,
    unroll_length=16,
    chunk_iters=10,
    num_iterations=30,
    checkpoint_every=10,
    dataset=ppo.DatasetConfig(collect=True, every=5, env_fraction=0.25),
)


@pytest.fixture(scope="module")
def env():
    return toy.make_env()


REWARDS = [forward_reward, still_reward, backward_reward, forward_reward]


@pytest.fixture(scope="module")
def trainer(env):
    """K = 4 in one program: forward, stand still, backward, and forward again."""
    return ppo.make_train(CFG, env, REWARDS, toy)


@pytest.fixture(scope="module")
def trained(trainer):
    return ppo.run(trainer, jax.random.PRNGKey(0), progress=False)


def test_return_and_loss_move_the_right_way(trained):
    m = trained.metrics
    assert m["step_reward"].shape == (30, 4)
    first, last = m["step_reward"][:5].mean(0), m["step_reward"][-5:].mean(0)
    assert last[0] > first[0] + 0.03, (first, last)  # forward speed reward grows
    assert last[1] > first[1], (first, last)  # the still candidate's penalty shrinks
    assert m["value_loss"][-5:, 1].mean() < m["value_loss"][:5, 1].mean()
    for name in (
        "episode_return",
        "episode_length",
        "falls",
        "episode_reward/forward",
        "episode_reward/still",
        "reward/forward",
        "kl",
        "lr",
        "entropy",
        "alive",
    ):
        assert name in m and np.all(np.isfinite(m[name])), name
    # Each candidate's components follow its own reward only.
    assert trainer_names(m) == {"forward", "still", "backward"}
    np.testing.assert_array_equal(m["reward/still"][:, [0, 2, 3]], 0.0)
    np.testing.assert_array_equal(m["reward/forward"][:, [1, 2]], 0.0)
    np.testing.assert_array_equal(m["reward/backward"][:, [0, 1, 3]], 0.0)


def test_a_loaded_policy_reuses_the_rollout_program_of_a_sliced_one(trainer, trained, env, tmp_path):
    # The bar check rolls out policies sliced from the training state, the judge and the final
    # evaluation ones loaded from disk (NumPy leaves): both must use one compiled program.
    from maroesl_jax.compile_clock import compile_clock

    # A restored or sharded training state is committed to its device; so is its slice.
    sliced = jax.device_put(trainer.policy(trained.state, 1), jax.local_devices()[0])
    first = ppo.rollout(sliced, env, 8, 24, jax.random.PRNGKey(5), env_spec=toy)
    loaded, _ = ppo.load_policy(ppo.save_policy(str(tmp_path / "pol"), sliced))
    assert isinstance(jax.tree.leaves(loaded.actor_params)[0], np.ndarray)
    with compile_clock() as clock:
        again = ppo.rollout(loaded, env, 8, 24, jax.random.PRNGKey(5), env_spec=toy)
    assert clock.n_compiles == 0 and clock.trace_s == 0.0, clock.as_dict()
    np.testing.assert_array_equal(first.reward_state.base_pos, again.reward_state.base_pos)


def test_a_rollout_compiled_ahead_from_shapes_is_the_one_a_trained_policy_loads(
    trainer, trained, env, tmp_path
):
    # pipeline.precompile builds the evaluation rollouts from a policy's shapes before any policy
    # is trained; the real rollout must then compile nothing new (in this process jit reuses the
    # build; in a later one, or after jax.clear_caches, the persistent cache hands it over).
    from jax.experimental.compilation_cache import compilation_cache as cc

    from maroesl_jax.compile_clock import compile_clock

    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the toy compiles fast
    cc.reset_cache()
    try:
        net, key = trainer.cfg.network, jax.random.PRNGKey(0)
        shapes = jax.eval_shape(lambda: ppo.make_policy(net, key, trainer.obs_size, trainer.action_size))
        task = toy.default_task(env)
        with compile_clock() as ahead:
            ppo.lower_rollout(shapes, env, 5, 13, jax.random.PRNGKey(0), env_spec=toy).compile()
            ppo.lower_rollout_many(shapes, env, 5, 13, jax.random.PRNGKey(0), task, 3, env_spec=toy).compile()
        sliced = trainer.policy(trained.state, 2)  # the bar check's
        loaded, _ = ppo.load_policy(ppo.save_policy(str(tmp_path / "pol"), sliced))  # the judge's
        with compile_clock() as real:
            for policy in (sliced, loaded):
                ppo.rollout(policy, env, 5, 13, jax.random.PRNGKey(9), env_spec=toy)
            # The judges' K at once, padded to the build's 3: a bar check's sliced and a judge's loaded.
            both = ppo.rollout_many(
                [sliced, loaded], env, 5, 13, jax.random.PRNGKey(9), [task] * 2, env_spec=toy, pad_to=3
            )
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
        cc.reset_cache()
    assert ahead.cache_misses == 2, ahead.as_dict()
    assert real.cache_misses == 0, real.as_dict()
    assert len(both) == 2  # the sliced policy and its loaded copy: the same rollout
    np.testing.assert_allclose(both[0].reward_state.base_pos, both[1].reward_state.base_pos, atol=1e-5)


@pytest.mark.parametrize("deterministic", [True, False], ids=["mean", "sampled"])
def test_policies_rolled_out_together_move_as_each_does_alone(trainer, trained, env, deterministic):
    """rollout_many gives every policy the reset keys and action noise of a rollout of its own, at
    its own std, whatever the padding (the judges compare candidates on common random numbers)."""
    policies = [trainer.policy(trained.state, k) for k in (2, 0, 1)]
    params = policies[1].actor_params  # one policy acts with a far wider std than the others
    wide = {"params": dict(params["params"], log_std=params["params"]["log_std"] + 1.5)}
    policies[1] = policies[1].replace(actor_params=wide)
    tasks = [toy.default_task(env)] * 3
    key = jax.random.PRNGKey(4)
    together = ppo.rollout_many(policies, env, 4, 11, key, tasks, deterministic, env_spec=toy, pad_to=5)
    for policy, traj in zip(policies, together):
        alone = ppo.rollout(policy, env, 4, 11, key, tasks[0], deterministic, env_spec=toy)
        np.testing.assert_allclose(traj.action, alone.action, atol=1e-5)
        np.testing.assert_allclose(traj.reward_state.base_pos, alone.reward_state.base_pos, atol=1e-5)
    assert not np.allclose(together[0].action, together[1].action)  # three policies, three rollouts


def trainer_names(m):
    return {n.split("/", 1)[1] for n in m if n.startswith("reward/")}


def test_population_policies_diverge(trainer, trained, env):
    speeds = []
    for k in range(4):
        traj = ppo.rollout(trainer.policy(trained.state, k), env, 8, 40, jax.random.PRNGKey(3), env_spec=toy)
        speeds.append(float(traj.reward_state.base_lin_vel[..., 0].mean()))
    assert speeds[0] > 1.0 and speeds[3] > 1.0, speeds  # both forward candidates go forward
    assert speeds[2] < -1.0, speeds  # the backward one goes backward
    assert abs(speeds[1]) < 0.5 * min(speeds[0], speeds[3]), speeds  # the still one stays slower


def test_same_seed_same_result_and_other_seed_differs(trainer):
    def one(seed):
        st, m, _ = trainer.train_chunk(trainer.init(jax.random.PRNGKey(seed)))
        return st, m

    a, ma = one(5)
    b, mb = one(5)
    c, _ = one(6)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(ma["loss"], mb["loss"])
    assert not np.array_equal(jax.tree.leaves(a.params)[0], jax.tree.leaves(c.params)[0])


def test_dataset_rewards_equal_relabeled(trained):
    ds = trained.dataset
    m = CFG.collect_envs
    per_candidate_collect = 30 // CFG.dataset.every * CFG.unroll_length * m
    assert len(ds) == 4 * per_candidate_collect
    assert set(np.unique(ds.iteration)) == {4, 9, 14, 19, 24, 29}  # the last iteration of every 5
    for k, fn in enumerate(REWARDS):
        rows = ds.for_candidate(k)
        relabeled, _ = fn(jax.tree.map(jnp.asarray, rows.reward_state))
        np.testing.assert_allclose(rows.reward, relabeled, rtol=1e-6, atol=1e-7)
        # next_obs is the successor of obs: within an iteration, row (t, env) -> (t + 1, env) when not done.
        obs = rows.obs.reshape(-1, CFG.unroll_length, m, rows.obs.shape[-1])
        nxt = rows.next_obs.reshape(obs.shape)
        done = rows.done.reshape(obs.shape[:3])
        same = done[:, :-1] == 0
        np.testing.assert_allclose(nxt[:, :-1][same], obs[:, 1:][same], rtol=1e-6)
        # The stored action is the one the env saw.
        np.testing.assert_allclose(rows.action, rows.reward_state.action, rtol=1e-6)


class _Kill(Exception):
    pass


def test_killed_run_resumes_from_checkpoint(trainer, tmp_path):
    key = jax.random.PRNGKey(1)
    full = ppo.run(trainer, key, run_dir=str(tmp_path / "full"), progress=False)

    def kill_at_30(it, metrics, state):
        if it == 30:  # after the chunk, before its checkpoint: the newest checkpoint is 20
            raise _Kill()

    run_dir = str(tmp_path / "killed")
    with pytest.raises(_Kill):
        ppo.run(trainer, key, run_dir=run_dir, progress=False, on_chunk=kill_at_30)
    assert ppo.Checkpointer(os.path.join(run_dir, "checkpoints")).latest_step() == 20
    with open(os.path.join(run_dir, "metrics", "candidate_1.jsonl"), "a") as f:
        f.write('{"iteration": 31, "env_st')  # a kill mid-append leaves a cut line
    resumed = ppo.run(trainer, key, run_dir=run_dir, progress=False)
    assert resumed.metrics["loss"].shape[0] == 10  # only the missing chunk was run
    for x, y in zip(jax.tree.leaves(full.state), jax.tree.leaves(resumed.state)):
        np.testing.assert_array_equal(x, y)
    lines = read_metrics(run_dir, 1)
    assert [r["iteration"] for r in lines] == list(range(1, 31))
    assert lines == [
        dict(r, wall_s=r2["wall_s"]) for r, r2 in zip(read_metrics(str(tmp_path / "full"), 1), lines)
    ]
    for x, y in zip(jax.tree.leaves(full.dataset), jax.tree.leaves(resumed.dataset)):
        np.testing.assert_array_equal(x, y)
    loaded = ppo.load_run_dataset(run_dir)
    assert len(loaded) == len(full.dataset)
    # What the run returns in memory is what its files hold (learn's phase 2 uses either).
    on_disk = ppo.load_run_dataset(str(tmp_path / "full"))
    assert jax.tree.structure(on_disk) == jax.tree.structure(full.dataset)
    for x, y in zip(jax.tree.leaves(full.dataset), jax.tree.leaves(on_disk)):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(x, y)
    with open(os.path.join(run_dir, "config.json")) as f:
        assert json.load(f)["ppo"]["num_envs"] == 16


def test_a_run_stopped_by_on_chunk_stays_stopped_when_stop_is_final(trainer, tmp_path):
    key = jax.random.PRNGKey(2)
    run_dir = str(tmp_path / "early")
    stop_at_10 = lambda it, metrics, state: it == 10  # noqa: E731 - "the bar is met after the first chunk"
    first = ppo.run(trainer, key, run_dir=run_dir, progress=False, on_chunk=stop_at_10, stop_is_final=True)
    assert first.iterations == 10 and first.ended_early
    assert ppo.Checkpointer(os.path.join(run_dir, "checkpoints")).latest_step() == 10
    again = ppo.run(trainer, key, run_dir=run_dir, progress=False, stop_is_final=True)
    assert again.iterations == 10 and again.ended_early and again.metrics == {}  # nothing trained
    for x, y in zip(jax.tree.leaves(first.state.params), jax.tree.leaves(again.state.params)):
        np.testing.assert_array_equal(x, y)
    # Without stop_is_final (a wall-clock budget), the same run dir goes on to its budget.
    rest = ppo.run(trainer, key, run_dir=run_dir, progress=False)
    assert rest.iterations == 30 and not rest.ended_early and rest.metrics["loss"].shape[0] == 20


def test_warm_start_reproduces_saved_policy(trainer, trained, env, tmp_path):
    saved = trainer.policy(trained.state, 0)
    path = ppo.save_policy(str(tmp_path / "pol"), saved, metadata={"from": "test"})
    loaded, user = ppo.load_policy(path)
    assert user == {"from": "test"}
    state = trainer.init(jax.random.PRNGKey(9), warm_start=loaded)
    obs = jax.random.normal(jax.random.PRNGKey(4), (32, trainer.obs_size)) * 2.0
    want = ppo.policy_action(saved, obs)
    for k in range(trainer.num_candidates):
        np.testing.assert_allclose(
            ppo.policy_action(trainer.policy(state, k), obs), want, rtol=1e-6, atol=1e-7
        )
    bad = ppo.make_policy(
        ppo.NetworkConfig(actor_hidden=(7,), critic_hidden=(7,)), jax.random.PRNGKey(0), trainer.obs_size, 12
    )
    with pytest.raises(ValueError, match="do not match the configured network"):
        trainer.init(jax.random.PRNGKey(0), warm_start=bad)


def test_killed_before_its_first_checkpoint_starts_clean(trainer, tmp_path):
    key = jax.random.PRNGKey(1)
    full = ppo.run(trainer, key, run_dir=str(tmp_path / "full"), progress=False)

    def kill_at_10(it, metrics, state):
        if it == 10:  # metrics 1..10 are written, checkpoint 10 is not
            raise _Kill()

    run_dir = str(tmp_path / "killed")
    with pytest.raises(_Kill):
        ppo.run(trainer, key, run_dir=run_dir, progress=False, on_chunk=kill_at_10)
    assert ppo.Checkpointer(os.path.join(run_dir, "checkpoints")).latest_step() is None
    # A kill between the dataset flush and the checkpoint leaves a part no checkpoint covers (named
    # off this run's save schedule, as after a stop at another iteration, so no save overwrites it).
    os.makedirs(os.path.join(run_dir, "dataset"), exist_ok=True)
    shutil.copy(
        os.path.join(tmp_path, "full", "dataset", "part_00000010.npz"),
        os.path.join(run_dir, "dataset", "part_00000015.npz"),
    )
    ppo.run(trainer, key, run_dir=run_dir, progress=False)
    assert [r["iteration"] for r in read_metrics(run_dir, 0)] == list(range(1, 31))
    assert len(ppo.load_run_dataset(run_dir)) == len(full.dataset)


def test_resume_false_over_a_finished_run_starts_over(trainer, trained, tmp_path):
    run_dir = str(tmp_path / "again")
    ppo.run(trainer, jax.random.PRNGKey(1), run_dir=run_dir, progress=False)
    other = ppo.run(trainer, jax.random.PRNGKey(0), run_dir=str(tmp_path / "other"), progress=False)
    again = ppo.run(trainer, jax.random.PRNGKey(0), run_dir=run_dir, progress=False, resume=False)
    assert again.metrics["loss"].shape[0] == 30  # trained from iteration 0, not restored at 30
    for x, y in zip(jax.tree.leaves(other.state), jax.tree.leaves(again.state)):
        np.testing.assert_array_equal(x, y)
    # Nothing of the first attempt is left: metric lines, dataset parts and checkpoints are the new run's.
    assert read_metrics(run_dir, 0) == [
        dict(r, wall_s=r2["wall_s"])
        for r, r2 in zip(read_metrics(str(tmp_path / "other"), 0), read_metrics(run_dir, 0))
    ]
    assert len(read_metrics(run_dir, 0)) == 30
    assert len(ppo.load_run_dataset(run_dir)) == len(other.dataset)
    restored, _ = ppo.Checkpointer(os.path.join(run_dir, "checkpoints")).restore(trainer.abstract_state())
    for x, y in zip(jax.tree.leaves(other.state), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(x, y)


def test_rollout_and_evaluate_on_toy(trainer, trained, env):
    pol = trainer.policy(trained.state, 0)
    traj = ppo.rollout(pol, env, 8, 40, jax.random.PRNGKey(0), env_spec=toy, reward_fn=forward_reward)
    assert traj.obs.shape == (40, 8, trainer.obs_size) and traj.reward.shape == (40, 8)
    np.testing.assert_allclose(traj.reward, forward_reward(traj.reward_state)[0], rtol=1e-6)
    assert ppo.qpos_from_trajectory(traj).shape == (40, 8, 19)
    # 8 x 2 s at dt 0.05 is the same rollout program as test_population_policies_diverge's.
    report = evaluate(
        pol,
        env,
        jax.random.PRNGKey(1),
        gait_spec=GaitSpec.for_gait("trot"),
        env_spec=toy,
        n_episodes=8,
        episode_s=2.0,
        warmup_s=0.5,
    )
    assert report.episodes == 8 and report.episode_s == pytest.approx(2.0)
    assert report.gait is not None and 0.0 <= report.gait_score <= 1.0
    assert report.commanded_speed == pytest.approx(0.6)
    assert report.mean_forward_speed > 1.0
    assert report.speed_error == pytest.approx(abs(report.mean_forward_speed - 0.6) / 0.6, rel=1e-5)
    assert 0 <= report.fall_free_episodes <= 8
    same = ppo.rollout(pol, env, 8, 40, jax.random.PRNGKey(1), env_spec=toy)  # evaluate's own rollout
    heights = np.asarray(same.reward_state.base_height)[10:]  # after the 0.5 s warm-up, no fall steps
    heights = heights[np.asarray(same.terminated)[10:] == 0]
    assert report.base_height_mean == pytest.approx(float(heights.mean()), rel=1e-5)
    assert report.base_height_p10 == pytest.approx(float(np.percentile(heights, 10)), rel=1e-5)
    json.dumps(report.to_dict())
    again, episodes = evaluate(
        pol,
        env,
        jax.random.PRNGKey(1),
        gait_spec=GaitSpec.for_gait("trot"),
        env_spec=toy,
        n_episodes=8,
        episode_s=2.0,
        warmup_s=0.5,
        return_trajectory=True,
    )
    assert again.to_dict() == report.to_dict()
    assert isinstance(episodes.obs, np.ndarray)  # on the host
    assert episodes.obs.shape == (40, 8, trainer.obs_size)
    np.testing.assert_array_equal(
        episodes.reward_state.base_height, np.asarray(same.reward_state.base_height)
    )


# --- NaN handling, value warm-up and the anchor share one small program ---------------------------

NAN_CFG = ppo.PPOConfig.tiny(
    num_envs=8,
    unroll_length=8,
    chunk_iters=2,
    num_iterations=4,
    checkpoint_every=2,
    value_warmup_iters=2,
    anchor="kl",
    anchor_coef=0.5,
)


@pytest.fixture(scope="module")
def nan_run(env, tmp_path_factory):
    trainer = ppo.make_train(NAN_CFG, env, [forward_reward, nan_reward], toy)
    warm = ppo.make_policy(NAN_CFG.network, jax.random.PRNGKey(42), trainer.obs_size, 12)
    run_dir = str(tmp_path_factory.mktemp("nan"))
    init = trainer.init(jax.random.PRNGKey(0), warm_start=warm)
    first = []
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        result = ppo.run(
            trainer,
            jax.random.PRNGKey(0),
            run_dir=run_dir,
            warm_start=warm,
            progress=False,
            on_chunk=lambda it, m, st: first.append(jax.device_get(st)) if it == 2 else None,
        )
    return trainer, warm, init, first[0], result, run_dir, err.getvalue()


def test_nan_stops_only_that_candidate(nan_run):
    trainer, warm, init, _, result, run_dir, messages = nan_run
    assert "candidate 1: reward became NaN/inf at iteration 1" in messages
    assert "candidate 0" not in messages
    assert [(s.candidate, s.iteration, s.reason) for s in result.stopped] == [(1, 1, "nan_reward")]
    alive = np.asarray(result.state.alive)
    assert alive.tolist() == [True, False]
    m = result.metrics
    assert m["alive"][:, 0].tolist() == [1, 1, 1, 1] and m["alive"][:, 1].tolist() == [0, 0, 0, 0]
    assert np.all(np.isfinite(m["loss"][:, 0]))
    # The stopped candidate keeps its initial (last good) parameters, also in the checkpoint.
    for x, y in zip(jax.tree.leaves(init.params), jax.tree.leaves(result.state.params)):
        np.testing.assert_array_equal(np.asarray(x)[1], np.asarray(y)[1])
    ck = ppo.Checkpointer(os.path.join(run_dir, "checkpoints"))
    restored, meta = ck.restore(trainer.abstract_state(warm_start=warm))
    assert meta["stopped"] == [{"candidate": 1, "iteration": 1, "reason": "nan_reward"}]
    for x, y in zip(jax.tree.leaves(init.params), jax.tree.leaves(restored.params)):
        np.testing.assert_array_equal(np.asarray(x)[1], np.asarray(y)[1])


def test_value_warmup_then_actor_moves_with_anchor(nan_run):
    trainer, warm, init, after_warmup, result, _, _ = nan_run
    actor0 = lambda st: [np.asarray(x)[0] for x in jax.tree.leaves(st.params["actor"])]  # noqa: E731
    critic0 = lambda st: [np.asarray(x)[0] for x in jax.tree.leaves(st.params["critic"])]  # noqa: E731
    for x, y in zip(jax.tree.leaves(warm.actor_params), actor0(after_warmup)):
        np.testing.assert_array_equal(x, y)  # 2 warm-up iterations: the actor is untouched
    assert any(not np.array_equal(x, y) for x, y in zip(critic0(init), critic0(after_warmup)))
    assert any(not np.array_equal(x, y) for x, y in zip(actor0(after_warmup), actor0(result.state)))
    # The warm-start normalizer is frozen, so during warm-up the policy is exactly the anchor.
    np.testing.assert_array_equal(result.metrics["anchor_loss"][:2, 0], 0.0)
    assert result.metrics["anchor_loss"][-1, 0] > 0.0


def test_precompile_fills_the_cache_so_a_later_trainer_compiles_nothing(tmp_path):
    """A trainer built anew for a later stage (another reward object, a policy loaded from disk as
    its warm start) loads init's and the chunk's programs that `precompile` built."""
    from maroesl_jax.compile_clock import compile_clock

    if not jax.config.jax_compilation_cache_dir:
        pytest.skip("the persistent compilation cache is off (MAROESL_XLA_CACHE=off)")

    # A program nobody compiled before in this cache (a static env number is in its text), and
    # small programs written to the cache too.
    drift = float(np.random.default_rng().uniform(2.0, 3.0))
    env = toy.make_env(toy.EnvParams(drift_limit=drift))
    cfg = dataclasses.replace(CFG, num_iterations=10, dataset=ppo.DatasetConfig(collect=False))
    old_min = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        ppo.make_train(cfg, env, [forward_reward], toy).precompile(warm_starts=("policy", "critic"))
        source = ppo.make_train(cfg, env, [forward_reward], toy)
        path = ppo.save_policy(str(tmp_path / "pol"), source.policy(source.init(jax.random.PRNGKey(1)), 0))
        loaded, _ = ppo.load_policy(path)

        key = jax.random.fold_in(jax.random.PRNGKey(2), 3)

        def first_chunk(e):
            later = ppo.make_train(cfg, e, [forward_reward], toy)
            with compile_clock() as clock:
                state = later.init(key, warm_start=loaded)
                jax.block_until_ready(later.train_chunk(state)[0])
            return clock

        ahead = first_chunk(env)
        # Not precompiled: its chunk (which steps the env) compiles; its init may be the same.
        cold = first_chunk(toy.make_env(toy.EnvParams(drift_limit=drift + 1.0)))
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old_min)
    assert ahead.cache_misses == 0 and ahead.cache_hits >= 2, ahead
    assert cold.cache_misses >= 1, cold
    with pytest.raises(ValueError, match="warm_starts"):
        source.precompile(warm_starts=("iql",))


def test_a_trainer_runs_the_programs_built_for_it_and_its_own_for_other_shapes(trainer, trained, env):
    """pipeline.precompile hands a PPO stage the programs its background build compiled: the stage
    then neither traces nor compiles, and computes what its own programs would; programs built for
    another population size are not used."""
    from maroesl_jax.compile_clock import compile_clock

    programs = [lowered.compile() for lowered in trainer.lower_ahead()]
    twin = ppo.make_train(CFG, env, REWARDS, toy).with_programs(programs)
    state = twin.init(jax.random.PRNGKey(3))
    with compile_clock() as clock:
        _, metrics, _ = twin.train_chunk(state)
    assert clock.n_compiles == 0 and clock.trace_s == 0.0, clock.as_dict()
    _, own, _ = trainer.train_chunk(trainer.init(jax.random.PRNGKey(3)))
    np.testing.assert_allclose(metrics["step_reward"], own["step_reward"], rtol=1e-6)
    smaller = ppo.make_train(CFG, env, REWARDS[:2], toy).with_programs(programs)
    _, metrics, _ = smaller.train_chunk(smaller.init(jax.random.PRNGKey(3)))
    assert metrics["step_reward"].shape[-1] == 2
