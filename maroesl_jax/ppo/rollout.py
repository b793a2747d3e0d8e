"""Policy rollouts: one jitted program of `n_envs` envs for `T` control steps.

    traj = rollout(policy, env, n_envs=10, T=1000, key=key, task=task)

What a rollout measures, the judge's rollouts and the final evaluation are in
maroesl_jax.evaluation (rollouts, judge_rollouts, final_eval).

Rollouts run the env's own auto-reset, so an env that falls starts a new episode and the
fall shows as `terminated`. `qpos_from_trajectory` gives MuJoCo qpos [T, n, 19] for rendering
(free joint: base_pos, base_quat; then the 12 joints FL, FR, RL, RR x (hip, thigh, calf)).
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from maroesl_jax.env.reward_state import RewardState
from maroesl_jax.ppo.envspec import EnvSpec, env_spec as _env_spec
from maroesl_jax.ppo.networks import Policy, policy_distribution
from maroesl_jax.treeutil import abstract_on_first_device, on_first_device, raw_key


@struct.dataclass
class Trajectory:
    """A batch of rollouts, time first: [T, n, ...].

    obs, privileged_obs: observations the actions were taken at; action: what the env got;
    reward_state: RewardState after each step (before an auto-reset); done / terminated /
    truncated: episode-end flags; reward: reward_fn's total when one was given, else None.
    """

    obs: jax.Array
    privileged_obs: jax.Array
    action: jax.Array
    reward_state: RewardState
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    reward: jax.Array | None = None


@partial(jax.jit, static_argnames=("n_envs", "T", "deterministic", "spec", "reward_fn", "action_clip"))
def _rollout(
    policy: Policy,
    env: Any,
    key: jax.Array,
    task: Any,
    *,
    n_envs: int,
    T: int,
    deterministic: bool,
    spec: EnvSpec,
    reward_fn: Callable | None,
    action_clip: float | None,
) -> Trajectory:
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(spec.reset, in_axes=(None, 0, None))(env, jax.random.split(k_reset, n_envs), task)
    v_step = jax.vmap(spec.step, in_axes=(None, 0, 0))

    def body(st, k):
        mean, log_std = policy_distribution(policy, st.obs)
        action = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)
        if action_clip is not None:
            action = jnp.clip(action, -action_clip, action_clip)
        nxt = v_step(env, st, action)
        reward = None if reward_fn is None else reward_fn(nxt.reward_state)[0]
        out = Trajectory(
            obs=st.obs,
            privileged_obs=st.privileged_obs,
            action=action,
            reward_state=nxt.reward_state,
            done=nxt.done,
            terminated=nxt.terminated,
            truncated=nxt.truncated,
            reward=reward,
        )
        return nxt, out

    _, traj = jax.lax.scan(body, state, jax.random.split(k_act, T))
    return traj


def rollout(
    policy: Policy,
    env: Any,
    n_envs: int,
    T: int,
    key: jax.Array,
    task: Any = None,
    deterministic: bool = True,
    env_spec: EnvSpec | Any = None,
    reward_fn: Callable | None = None,
    action_clip: float | None = None,
) -> Trajectory:
    """Run `n_envs` envs for `T` control steps with `policy` (mean action if deterministic).

    task: a Task (default: the env's default task); env_spec: EnvSpec or env module (default Go2);
    reward_fn: optional batched reward fn whose total is stored in traj.reward.
    One compile per (env, n_envs, T, deterministic, reward_fn) combination.
    """
    # Placed alike, a policy sliced from a training state (the bar check) and one loaded from disk
    # (the judge, the final evaluation) use one compiled program.
    args, kw = _arguments(env, n_envs, T, key, task, deterministic, env_spec, reward_fn, action_clip)
    return _rollout(on_first_device(policy), *args, **kw)


def lower_rollout(
    policy_shapes: Policy,
    env: Any,
    n_envs: int,
    T: int,
    key: jax.Array,
    task: Any = None,
    deterministic: bool = True,
    env_spec: EnvSpec | Any = None,
):
    """The lowered program that `rollout(policy, env, n_envs, T, key, task, deterministic, env_spec)`
    runs, for a policy of these shapes (e.g. jax.eval_shape of networks.make_policy). `.compile()`
    it ahead of the first rollout (in a background thread, say): JAX's persistent compilation cache
    then holds the program, and the rollout loads it instead of compiling it."""
    args, kw = _arguments(env, n_envs, T, key, task, deterministic, env_spec, None, None)
    return _rollout.lower(abstract_on_first_device(policy_shapes), *args, **kw)


def _arguments(env, n_envs, T, key, task, deterministic, env_spec, reward_fn, action_clip) -> tuple:
    """_rollout's arguments after the policy, as rollout and lower_rollout both pass them."""
    env_spec = _env_spec(env_spec)
    if n_envs < 1 or T < 1:
        raise ValueError(f"rollout needs n_envs >= 1 and T >= 1, got {n_envs}, {T}")
    task = env_spec.default_task(env) if task is None else task
    task, key = on_first_device((task, raw_key(key)))
    kw = dict(
        n_envs=n_envs,
        T=T,
        deterministic=deterministic,
        spec=env_spec,
        reward_fn=reward_fn,
        action_clip=action_clip,
    )
    return (env, key, task), kw


def qpos_from_trajectory(traj: Trajectory) -> np.ndarray:
    """MuJoCo qpos [T, n, 19] (base_pos, base_quat w-x-y-z, 12 joints) for rendering."""
    rs = traj.reward_state
    return np.concatenate(
        [np.asarray(rs.base_pos), np.asarray(rs.base_quat), np.asarray(rs.joint_pos)], axis=-1
    )
