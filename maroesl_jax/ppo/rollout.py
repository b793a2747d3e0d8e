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
from typing import Any, Callable, Sequence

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


def _step_record(st, action: jax.Array, nxt, reward: jax.Array | None = None) -> Trajectory:
    """One step of a trajectory: what the action was taken at, and what the env gave back."""
    return Trajectory(
        obs=st.obs,
        privileged_obs=st.privileged_obs,
        action=action,
        reward_state=nxt.reward_state,
        done=nxt.done,
        terminated=nxt.terminated,
        truncated=nxt.truncated,
        reward=reward,
    )


def _rollout_body(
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
        return nxt, _step_record(st, action, nxt, reward)

    _, traj = jax.lax.scan(body, state, jax.random.split(k_act, T))
    return traj


_rollout = jax.jit(
    _rollout_body, static_argnames=("n_envs", "T", "deterministic", "spec", "reward_fn", "action_clip")
)


@partial(jax.jit, static_argnames=("n_envs", "T", "deterministic", "spec"))
def _rollout_many(
    policies: Policy, env: Any, key: jax.Array, tasks: Any, *, n_envs: int, T: int, deterministic: bool, spec
) -> Trajectory:
    """K policies (stacked on a leading axis, one task each) as K groups of n_envs envs of one env
    batch, every group from the same reset keys and action noise as `_rollout_body`'s: [T, K * n, ...].

    The envs are one vmap over K * n, as in a single rollout, not a vmap over K of a vmap over n:
    that traces about three times as long, and it shares its batched physics with the PPO chunk (a
    vmap over candidates of a vmap over envs), whose program text then depended on which of the two
    was traced first in the process, and a background build of it missed its stage (CPU, tiny)."""
    k = jax.tree.leaves(tasks)[0].shape[0]
    k_reset, k_act = jax.random.split(key)
    keys = jnp.tile(jax.random.split(k_reset, n_envs), (k, 1))
    group_tasks = jax.tree.map(lambda x: jnp.repeat(x, n_envs, axis=0), tasks)
    state = jax.vmap(spec.reset, in_axes=(None, 0, 0))(env, keys, group_tasks)
    v_step = jax.vmap(spec.step, in_axes=(None, 0, 0))

    def body(st, key_t):
        obs = st.obs.reshape(k, n_envs, -1)
        mean, log_std = jax.vmap(policy_distribution)(policies, obs)  # [K, n, A], [K, A]
        if not deterministic:  # each group the noise of a rollout of its own, at its own std
            std = jnp.exp(log_std).reshape(k, -1, mean.shape[-1])  # [K, 1 or n, A]
            mean = mean + std * jax.random.normal(key_t, mean.shape[1:])
        action = mean.reshape(k * n_envs, -1)
        nxt = v_step(env, st, action)
        return nxt, _step_record(st, action, nxt)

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


def rollout_many(
    policies: Sequence[Policy],
    env: Any,
    n_envs: int,
    T: int,
    key: jax.Array,
    tasks: Sequence[Any],
    deterministic: bool = True,
    env_spec: EnvSpec | Any = None,
    pad_to: int | None = None,
) -> list[Trajectory]:
    """`rollout` of K policies (each with its own task) in one program, all from the same keys
    (common random numbers): K small rollouts one after another are each bound by the length of
    the episode, not by the GPU, and together they cost about one. pad_to: run this many, the
    last policy repeated, so that every K up to it shares one compiled program. Returns the K
    trajectories on the host."""
    policies, tasks = list(policies), list(tasks)
    if not policies or len(tasks) != len(policies):
        raise ValueError(
            f"rollout_many needs one task per policy, got {len(policies)} policies, {len(tasks)} tasks"
        )
    k = len(policies)
    n = max(k, pad_to or k)
    args, kw = _arguments_many(env, n_envs, T, key, tasks[0], deterministic, env_spec)
    stacked = _stack([*policies, *[policies[-1]] * (n - k)])
    stacked_tasks = on_first_device(_stack([*tasks, *[tasks[-1]] * (n - k)]))
    traj = jax.device_get(_rollout_many(on_first_device(stacked), args[0], args[1], stacked_tasks, **kw))
    # [T, n_pad * n_envs, ...] -> each policy's [T, n_envs, ...]
    return [jax.tree.map(lambda x: x[:, i * n_envs : (i + 1) * n_envs], traj) for i in range(k)]


def lower_rollout_many(
    policy_shapes: Policy,
    env: Any,
    n_envs: int,
    T: int,
    key: jax.Array,
    task: Any,
    k: int,
    deterministic: bool = True,
    env_spec: EnvSpec | Any = None,
):
    """The lowered program that `rollout_many` runs for k policies of these shapes (after pad_to)."""
    args, kw = _arguments_many(env, n_envs, T, key, task, deterministic, env_spec)
    stacked = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((k, *np.shape(x)), x.dtype), (policy_shapes, args[2])
    )
    policies, tasks = abstract_on_first_device(stacked)
    return _rollout_many.lower(policies, args[0], args[1], tasks, **kw)


def _arguments_many(env, n_envs, T, key, task, deterministic, env_spec) -> tuple:
    """_rollout_many's (env, key, task) and static keywords, as rollout_many and lower_rollout_many
    both pass them (the single rollout's, without its reward_fn and action_clip)."""
    args, kw = _arguments(env, n_envs, T, key, task, deterministic, env_spec, None, None)
    return args, {name: kw[name] for name in ("n_envs", "T", "deterministic", "spec")}


def _stack(trees: list) -> Any:
    """Leafwise stack on the host (small trees: policies and tasks), so that no stack op compiles."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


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
