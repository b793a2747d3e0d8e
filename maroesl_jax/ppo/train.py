"""PPO for a population of K reward candidates, as one jitted program.

    trainer = make_train(cfg, env, reward_fns, env_spec(go2))   # K = len(reward_fns)
    state = trainer.init(key, tasks=None, warm_start=None)       # TrainState, every leaf [K, ...]
    state, metrics, data = trainer.train_chunk(state)            # cfg.chunk_iters iterations
    metrics[name]: [chunk_iters, K];  data: Dataset [G, K, T, M] or None

One iteration per candidate (`iteration`, vmapped over K by `chunk`, envs vmapped inside) is
five pure functions of a static `Setup`: `collect` rolls out unroll_length steps with the sampled
policy (reward = candidate's reward fn, chosen by index, - termination penalty); `normalizers`
updates the observation statistics; `advantages` computes GAE with truncation bootstrapping and
the flat batch; `update` runs num_epochs x num_minibatches Adam steps with an adaptive learning
rate; `metrics` reduces the iteration's numbers; and `nan_guard` freezes a broken candidate
(state kept at its last good values) while the others go on. The Python loop (checkpoints, logs,
dataset files) lives in `maroesl_jax.ppo.runner.run`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from typing import Any, Callable, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import PartitionSpec as P

from maroesl_jax.env.reward_state import RewardState, random_reward_state
from maroesl_jax.ppo.config import PPOConfig
from maroesl_jax.ppo.dataset import Dataset
from maroesl_jax.ppo.envspec import EnvSpec, env_spec as _env_spec
from maroesl_jax.ppo.gae import compute_gae
from maroesl_jax.ppo.losses import PPOBatch, ppo_loss
from maroesl_jax.ppo.networks import (
    Policy,
    gaussian_log_prob,
    init_actor_params,
    init_critic_params,
    make_actor,
    make_critic,
)
from maroesl_jax.ppo.normalizer import NormalizerState, init_normalizer, normalize, update_normalizer
from maroesl_jax.sharding import (
    candidate_mesh,
    candidate_sharding,
    candidate_spec,
    map_candidates,
    replicate,
    replicated,
    shard_candidates,
)
from maroesl_jax.treeutil import (
    abstract_on_first_device,
    all_finite,
    checked,
    on_first_device,
    raw_key,
    where_tree,
)

RewardFn = Callable[[RewardState], tuple[jax.Array, dict[str, jax.Array]]]
StackedRewardFn = Callable[..., tuple[jax.Array, dict[str, jax.Array]]]  # (k, s, table=None)


# --- rewards -----------------------------------------------------------------------------------


def reward_component_names(fn: RewardFn) -> tuple[str, ...]:
    """Component names of a reward fn, found by tracing it on a dummy batch (no FLOPs)."""
    _, comps = jax.eval_shape(fn, random_reward_state(jax.random.PRNGKey(0), 2))
    return tuple(comps)


def stack_reward_fns(fns: Sequence[RewardFn]) -> tuple[StackedRewardFn, tuple[str, ...]]:
    """One fn (k, s, table=None) -> (total [N], components) choosing candidate k's reward with lax.switch
    (table: reward_constant_table's, where compiled rewards read their constants).

    Components are the union of all candidates' names (first-appearance order), zero where a
    candidate lacks one. Compiled rewards (rewards.compile_reward) go through
    rewards.stack_rewards; plain callables (tests, hand-written rewards) through the same logic
    here. Under vmap over k, every branch is evaluated (cheap next to the physics).
    """
    fns = list(fns)
    if not fns:
        raise ValueError("need at least one reward function")
    bad = [f for f in fns if not callable(f)]
    if bad:
        raise TypeError(
            f"reward functions must be callables s -> (total, components), got {type(bad[0]).__name__}"
        )
    from maroesl_jax.rewards.compiler import RewardFn as CompiledReward

    if all(isinstance(f, CompiledReward) for f in fns):
        from maroesl_jax.rewards.relabel import stack_rewards

        stacked = stack_rewards(fns)
        return stacked, stacked.component_names
    names: list[str] = []
    for fn in fns:
        names += [n for n in reward_component_names(fn) if n not in names]
    names = tuple(names)

    def padded(fn):
        def f(s):
            total, comps = fn(s)
            for what, x in {"total": total, **{f"component {n!r}": c for n, c in comps.items()}}.items():
                checked(
                    chex.assert_shape,
                    x,
                    s.base_height.shape,
                    message=f"reward function {getattr(fn, '__name__', fn)!r}: its {what} must have the batch "
                    f"shape {s.base_height.shape}, one value per env (reduce feet/joint axes)",
                )
            zero = jnp.zeros_like(total)
            return total, {n: comps.get(n, zero).astype(total.dtype) for n in names}

        return f

    branches = [padded(fn) for fn in fns]
    if len(branches) == 1:
        return (lambda k, s, table=None: branches[0](s)), names

    def stacked_fn(k, s, table=None):  # plain callables have no lifted constants: `table` is unused
        return jax.lax.switch(k, branches, s)

    return stacked_fn, names


@dataclasses.dataclass(frozen=True)
class _Prebuilt:
    """A jitted function that first tries executables compiled ahead for it (jax.stages.Compiled)."""

    compiled: tuple
    jitted: Callable

    def __call__(self, *args):
        if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args)):  # not under eval_shape
            for program in self.compiled:
                try:
                    return program(*args)
                except (TypeError, ValueError):  # built for other argument types, structure or placement
                    continue
        return self.jitted(*args)

    def __getattr__(self, name: str):  # lower, trace, ...: the jitted function's
        if name in ("compiled", "jitted"):  # not set yet (a copy being built)
            raise AttributeError(name)
        return getattr(self.jitted, name)


def reward_signature(fns: Sequence[RewardFn]) -> str:
    """What a PPO program knows of its K rewards: a digest of the stacked reward's jaxpr, with the
    constants table as an input. Two reward lists with one signature differ only in their numbers,
    so a program built for one runs the other (Trainer.with_programs' check)."""
    stacked, _ = stack_reward_fns(fns)
    table = reward_constant_table(stacked, len(fns))
    probe = jax.eval_shape(lambda: random_reward_state(jax.random.PRNGKey(0), 2))
    every = lambda t, s: jax.vmap(lambda k: stacked(k, s, t))(jnp.arange(len(fns)))  # noqa: E731
    text = str(jax.make_jaxpr(every)(table, probe))
    return hashlib.sha256(text.encode()).hexdigest()


def reward_constant_table(reward: StackedRewardFn, num_k: int) -> np.ndarray:
    """[K, P] constants of compiled rewards (rewards.constants), a program input of the PPO chunk
    so that a second skill whose rewards differ only in numbers loads the first one's program;
    a [K, 1] placeholder for plain callables."""
    table = getattr(reward, "constant_table", None)
    return table() if callable(table) else np.zeros((num_k, 1), np.float32)


# --- state -------------------------------------------------------------------------------------


@struct.dataclass
class WarmStart:
    """Start training from a given policy (e.g. the IQL actor).

    policy: actor params (networks.make_actor layout) + obs normalizer.
    critic_params: optional critic params (make_critic layout); None: a fresh critic.
    privileged_norm: optional critic-input normalizer; None: a fresh one.
    freeze_normalizer: keep the given normalizers fixed (default), so the policy keeps acting
      exactly as the given one did; False lets PPO's running statistics move them.
    """

    policy: Policy
    critic_params: Any = None
    privileged_norm: NormalizerState | None = None
    freeze_normalizer: bool = struct.field(pytree_node=False, default=True)


@struct.dataclass
class EpisodeAccumulator:
    """Running sums of the episodes in progress, per env [N]."""

    ret: jax.Array
    length: jax.Array
    components: dict


@struct.dataclass
class Anchor:
    """The policy the anchor loss pulls towards (the initial policy)."""

    actor_params: Any
    obs_norm: NormalizerState


@struct.dataclass
class TrainState:
    """State of the population. Every leaf has a leading candidate axis [K, ...].

    params = {"actor": ..., "critic": ...}; opt_state: Adam state of params; lr: current
    learning rate; obs_norm / priv_norm: actor / critic input statistics; env_state: EnvState
    [K, N]; task: Task per candidate; episode: running episode sums; anchor: initial policy
    (None unless cfg.anchor != "none"); key: PRNG key (uint32[2]); iteration: int32 iterations
    done; candidate: int32 reward index; alive: False once a NaN stopped the candidate;
    freeze_obs_norm / freeze_priv_norm: keep that normalizer fixed (warm start).
    """

    params: dict
    opt_state: Any
    lr: jax.Array
    obs_norm: NormalizerState
    priv_norm: NormalizerState
    env_state: Any
    task: Any
    episode: EpisodeAccumulator
    anchor: Anchor | None
    key: jax.Array
    iteration: jax.Array
    candidate: jax.Array
    alive: jax.Array
    freeze_obs_norm: jax.Array
    freeze_priv_norm: jax.Array


@struct.dataclass
class _Step:
    """Per-step rollout record [N, ...] (stacked to [T, N, ...] by the scan)."""

    obs: jax.Array
    privileged_obs: jax.Array
    action: jax.Array  # sampled, what the log-prob is of
    reward: jax.Array  # PPO reward: candidate reward - termination penalty
    terminated: jax.Array
    done: jax.Array
    next_privileged_obs: jax.Array


def _strong(tree):
    """Drop weak types, so a state restored from a checkpoint (always strongly typed) hits the same
    compiled program as a fresh one."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, x.dtype), tree)


WARM_START_KINDS = ("none", "policy", "critic")  # Trainer.precompile's warm starts


# --- trainer -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The compiled pieces of one PPO setup (see the module docstring).

    init(key, tasks=None, warm_start=None) -> TrainState
      tasks: None (env default task for all), one Task (broadcast), a list of K Tasks, or a
      Task with a leading K axis. warm_start: WarmStart or Policy, shared by all candidates.
    train_chunk(state) -> (state, metrics {name: [chunk_iters, K]}, Dataset [G, K, T, M] | None)
    mesh: the candidate mesh when cfg.devices is set (state split over K, metrics replicated,
      data split over its K axis), else None.
    """

    cfg: PPOConfig
    env: Any
    spec: EnvSpec
    num_candidates: int
    component_names: tuple[str, ...]
    obs_size: int
    privileged_obs_size: int
    action_size: int
    _init: Callable = dataclasses.field(repr=False)
    _chunk: Callable = dataclasses.field(repr=False)
    reward_constants: Any = dataclasses.field(default=None, repr=False)  # [K, P], an input of _chunk
    mesh: Any = None
    _mesh_env: Any = dataclasses.field(default=None, repr=False)  # env replicated on the mesh, once

    def init(
        self, key: jax.Array, tasks: Any = None, warm_start: WarmStart | Policy | None = None
    ) -> TrainState:
        if isinstance(warm_start, Policy):
            warm_start = WarmStart(policy=warm_start)
        if warm_start is not None:
            self._check_warm_start(warm_start)
            if self.mesh is None:  # committed to the device whatever it was loaded as (NumPy
                # from disk, say): one init program for either, the one `precompile` builds
                warm_start = on_first_device(warm_start)
        return self._init(self.env, raw_key(key), self.stack_tasks(tasks), warm_start)

    def train_chunk(self, state: TrainState) -> tuple[TrainState, dict, Dataset | None]:
        if self.mesh is not None:  # e.g. a state restored from a checkpoint onto one device
            return self._chunk(self._mesh_env, shard_candidates(state, self.mesh), self.reward_constants)
        return self._chunk(self.env, state, self.reward_constants)

    def stack_tasks(self, tasks: Any) -> Any:
        k = self.num_candidates
        if tasks is None:
            tasks = self.spec.default_task(self.env)
        if isinstance(tasks, (list, tuple)):
            if len(tasks) != k:
                raise ValueError(
                    f"got {len(tasks)} tasks for {k} reward candidates; pass one task or one per candidate"
                )
            return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *tasks)
        single = jax.tree.map(jnp.asarray, tasks)
        ref = jax.tree.map(jnp.asarray, self.spec.default_task(self.env))
        ndims = {jnp.ndim(a) - jnp.ndim(b) for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(ref))}
        if ndims == {0}:
            return jax.tree.map(lambda x: jnp.broadcast_to(x, (k, *x.shape)), single)
        if ndims == {1} and all(x.shape[0] == k for x in jax.tree.leaves(single)):
            return single
        raise ValueError(f"tasks must be one Task, K={k} Tasks, or a Task with a leading axis of {k}")

    def policy(self, state: TrainState, k: int = 0) -> Policy:
        """Candidate k's policy (actor params + obs normalizer), without the K axis."""
        sel = jax.tree.map(lambda x: x[k], (state.params["actor"], state.obs_norm))
        return Policy(
            actor_params=sel[0], obs_norm=sel[1], net=self.cfg.network, action_size=self.action_size
        )

    def policies(self, state: TrainState) -> Policy:
        """All K policies stacked (leading K axis), e.g. for jax.vmap(rollout)."""
        return Policy(
            actor_params=state.params["actor"],
            obs_norm=state.obs_norm,
            net=self.cfg.network,
            action_size=self.action_size,
        )

    def abstract_state(self, tasks: Any = None, warm_start: WarmStart | Policy | None = None) -> TrainState:
        """Shapes/dtypes of init's output, without computing it (checkpoint restore target)."""
        if isinstance(warm_start, Policy):
            warm_start = WarmStart(policy=warm_start)
        return jax.eval_shape(
            self._init, self.env, jax.random.PRNGKey(0), self.stack_tasks(tasks), warm_start
        )

    def with_programs(self, compiled: Sequence[Any]) -> "Trainer":
        """This trainer calling programs built for it ahead (lower_ahead's, compiled, in its order:
        the inits, then the chunk) instead of tracing, lowering and loading its own from the
        compilation cache (on an H200, 13-15 s of a PPO stage's start); a call they do not fit
        (other shapes, a warm start of another kind) goes to its own programs."""
        if self.mesh is not None or not compiled:
            return self
        *inits, chunk = compiled
        return dataclasses.replace(
            self, _init=_Prebuilt(tuple(inits), self._init), _chunk=_Prebuilt((chunk,), self._chunk)
        )

    def precompile(self, tasks: Any = None, warm_starts: Sequence[str] = ("none",)) -> None:
        """Build the programs of init and train_chunk for these tasks without running them, so that
        JAX's persistent compilation cache holds them when a trainer of the same setup (a later
        stage's, built anew) first calls them: a later PPO stage can compile while an earlier one
        trains. warm_starts: init's program for each of "none", "policy" (a policy of this
        network, as a fine-tune from a trained PPO policy starts) and "critic" (a policy with a
        critic and its input normalizer, as IQL hands over); the chunk's program is one for all."""
        for lowered in self.lower_ahead(tasks, warm_starts):
            lowered.compile()

    def lower_ahead(self, tasks: Any = None, warm_starts: Sequence[str] = ("none",)) -> list:
        """The lowered (jax.stages.Lowered) programs that `precompile` compiles: tracing and
        lowering, which must not overlap a jax.clear_caches, apart from the backend compile,
        which may run in another thread."""
        bad = [w for w in warm_starts if w not in WARM_START_KINDS]
        if bad or not warm_starts:
            raise ValueError(
                f"precompile: warm_starts must be some of {WARM_START_KINDS}, got {tuple(warm_starts)}"
            )
        if self.mesh is not None:
            raise NotImplementedError("precompile covers one device (cfg.devices None)")
        key = raw_key(jax.random.PRNGKey(0))
        stacked = self.stack_tasks(tasks)
        starts = [abstract_on_first_device(self._abstract_warm_start(w)) for w in warm_starts]
        lowered = [self._init.lower(self.env, key, stacked, ws) for ws in starts]
        state = abstract_on_first_device(jax.eval_shape(self._init, self.env, key, stacked, starts[0]))
        return [*lowered, self._chunk.lower(self.env, state, self.reward_constants)]

    def _abstract_warm_start(self, kind: str) -> WarmStart | None:
        if kind == "none":
            return None
        net, key = self.cfg.network, jax.random.PRNGKey(0)
        policy = Policy(
            actor_params=jax.eval_shape(lambda: init_actor_params(net, key, self.obs_size, self.action_size)),
            obs_norm=jax.eval_shape(lambda: init_normalizer(self.obs_size)),
            net=net,
            action_size=self.action_size,
        )
        if kind == "policy":
            return WarmStart(policy=policy)
        return WarmStart(
            policy=policy,
            critic_params=jax.eval_shape(lambda: init_critic_params(net, key, self.privileged_obs_size)),
            privileged_norm=jax.eval_shape(lambda: init_normalizer(self.privileged_obs_size)),
        )

    def env_steps_per_iteration(self) -> int:
        return self.num_candidates * self.cfg.num_envs * self.cfg.unroll_length

    def _check_warm_start(self, ws: WarmStart) -> None:
        net = self.cfg.network
        want = jax.eval_shape(
            lambda: init_actor_params(net, jax.random.PRNGKey(0), self.obs_size, self.action_size)
        )
        _check_tree(
            ws.policy.actor_params,
            want,
            "warm-start actor params",
            f"build the actor with maroesl_jax.ppo.networks.make_actor(cfg.network, {self.action_size}) "
            f"for obs size {self.obs_size}, with cfg.network = {net}",
        )
        if ws.policy.obs_norm.mean.shape != (self.obs_size,):
            raise ValueError(
                f"warm-start obs normalizer has shape {ws.policy.obs_norm.mean.shape}, "
                f"expected ({self.obs_size},)"
            )
        if ws.critic_params is not None:
            want_c = jax.eval_shape(
                lambda: init_critic_params(net, jax.random.PRNGKey(0), self.privileged_obs_size)
            )
            _check_tree(
                ws.critic_params,
                want_c,
                "warm-start critic params",
                f"build it with make_critic(cfg.network) for privileged obs size {self.privileged_obs_size}",
            )
        if ws.privileged_norm is not None and ws.privileged_norm.mean.shape != (self.privileged_obs_size,):
            raise ValueError(
                f"warm-start privileged normalizer has shape {ws.privileged_norm.mean.shape}, "
                f"expected ({self.privileged_obs_size},)"
            )


def _check_tree(got, want, what: str, fix: str) -> None:
    g = jax.tree_util.tree_flatten_with_path(got)[0]
    w = jax.tree_util.tree_flatten_with_path(want)[0]
    gs = {jax.tree_util.keystr(p): tuple(np.shape(x)) for p, x in g}
    ws = {jax.tree_util.keystr(p): tuple(x.shape) for p, x in w}
    if gs != ws:
        diff = sorted(set(gs.items()) ^ set(ws.items()))[:6]
        raise ValueError(f"{what} do not match the configured network (differences: {diff}); {fix}")


# --- one iteration of one candidate, as named pieces -------------------------------------------


@dataclasses.dataclass(frozen=True)
class Setup:
    """The static pieces of one PPO setup that the iteration functions close over (never traced):
    the config, the stacked reward and its component names, the networks and the optimizer, and
    the env functions vmapped over the N envs of a candidate."""

    cfg: PPOConfig
    reward: StackedRewardFn  # (k, reward_state [N], table) -> (total [N], {name: [N]})
    names: tuple[str, ...]
    actor: Any
    critic: Any
    tx: Any  # optax transformation; the learning rate is applied outside it
    reset: Callable  # (env, keys [N], task) -> EnvState [N]
    step: Callable  # (env, EnvState [N], action [N, A]) -> EnvState [N]
    num_candidates: int
    obs_size: int
    privileged_obs_size: int
    action_size: int

    def norm(self, stats: NormalizerState, x: jax.Array) -> jax.Array:
        return normalize(stats, x, clip=self.cfg.network.obs_clip)


@struct.dataclass
class Rollout:
    """What `collect` gives back for one candidate."""

    env_state: Any  # EnvState [N] after the unroll
    episode: EpisodeAccumulator  # episodes still in progress
    sums: dict  # {statistic: []} per-env statistics summed over envs and steps (see _env_step)
    traj: _Step  # [T, N, ...]
    data: Dataset | None  # [T, M, ...] rows for the offline dataset, None unless collecting


@struct.dataclass
class SGDBatch:
    """What `advantages` gives to `update` and `metrics`."""

    samples: PPOBatch  # [T * N, ...] flat, inputs normalized
    old_log_std: jax.Array  # [A] the rollout policy's
    anchor_log_std: jax.Array  # [A] the anchor policy's (zeros without an anchor)
    values: jax.Array  # [T, N] V(s_t)
    advantage: jax.Array  # [T, N] GAE


def init_candidate(setup: Setup, env, key, k_index, task, warm: WarmStart | None) -> TrainState:
    """Candidate k_index's fresh state: networks (or the warm start), N env resets, zero sums."""
    cfg, names = setup.cfg, setup.names
    k_actor, k_critic, k_env, k_next = jax.random.split(key, 4)
    if warm is None:
        actor_params = init_actor_params(cfg.network, k_actor, setup.obs_size, setup.action_size)
        obs_norm = init_normalizer(setup.obs_size)
    else:
        actor_params, obs_norm = warm.policy.actor_params, warm.policy.obs_norm
    critic_params = init_critic_params(cfg.network, k_critic, setup.privileged_obs_size)
    priv_norm = init_normalizer(setup.privileged_obs_size)
    if warm is not None and warm.critic_params is not None:
        critic_params = warm.critic_params
    if warm is not None and warm.privileged_norm is not None:
        priv_norm = warm.privileged_norm
    params = {"actor": actor_params, "critic": critic_params}
    env_state = setup.reset(env, jax.random.split(k_env, cfg.num_envs), task)
    zeros = jnp.zeros((cfg.num_envs,), jnp.float32)
    episode = EpisodeAccumulator(ret=zeros, length=zeros, components={n: zeros for n in names})
    anchor = Anchor(actor_params=actor_params, obs_norm=obs_norm) if cfg.anchor != "none" else None
    freeze = warm is not None and warm.freeze_normalizer
    freeze_priv = freeze and warm.privileged_norm is not None
    return TrainState(
        params=params,
        opt_state=setup.tx.init(params),
        lr=jnp.asarray(cfg.learning_rate, jnp.float32),
        obs_norm=obs_norm,
        priv_norm=priv_norm,
        env_state=env_state,
        task=task,
        episode=episode,
        anchor=anchor,
        key=k_next,
        iteration=jnp.zeros((), jnp.int32),
        candidate=jnp.asarray(k_index, jnp.int32),
        alive=jnp.asarray(True),
        freeze_obs_norm=jnp.asarray(freeze),
        freeze_priv_norm=jnp.asarray(freeze_priv),
    )


def init_population(setup: Setup, env, key, tasks, warm: WarmStart | None) -> TrainState:
    """All K candidates' states (tasks with a leading K axis, one warm start shared)."""
    keys = jax.random.split(key, setup.num_candidates)
    init = jax.vmap(functools.partial(init_candidate, setup), in_axes=(None, 0, 0, 0, None))
    return _strong(init(env, keys, jnp.arange(setup.num_candidates), tasks, warm))


def _dataset_rows(cfg: PPOConfig, s: TrainState, env_state, env_action, nxt, total, done, term) -> Dataset:
    """The first cfg.collect_envs envs' transitions of one step, as dataset rows [M, ...]."""
    n_collect = cfg.collect_envs
    sl = lambda x: x[:n_collect]  # noqa: E731
    return Dataset(
        obs=sl(env_state.obs),
        privileged_obs=sl(env_state.privileged_obs),
        action=sl(env_action),
        next_obs=sl(nxt.final_obs),
        next_privileged_obs=sl(nxt.final_privileged_obs),
        reward=sl(total),
        done=sl(done),
        terminated=sl(term),
        truncated=sl(nxt.truncated.astype(jnp.float32)),
        reward_state=jax.tree.map(sl, nxt.reward_state),
        candidate_id=jnp.full((n_collect,), s.candidate, jnp.int32),
        iteration=jnp.full((n_collect,), s.iteration, jnp.int32),
        source_id=jnp.zeros((n_collect,), jnp.int32),
    )


def _env_step(setup: Setup, env, s: TrainState, table, carry, key):
    """One step of candidate s's N envs with its sampled policy: the scan body of `collect`."""
    cfg, names = setup.cfg, setup.names
    env_state, ep, acc = carry
    mean, log_std = setup.actor.apply(s.params["actor"], setup.norm(s.obs_norm, env_state.obs))
    action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    env_action = action if cfg.action_clip is None else jnp.clip(action, -cfg.action_clip, cfg.action_clip)
    nxt = setup.step(env, env_state, env_action)
    total, comps = setup.reward(s.candidate, nxt.reward_state, table)
    done, term = nxt.done.astype(jnp.float32), nxt.terminated.astype(jnp.float32)
    ret, length = ep.ret + total, ep.length + 1.0
    comp_sums = {n: ep.components[n] + comps[n] for n in names}
    # Per-env sums (elementwise, fused); reduced over envs once after the unroll.
    step_stats = dict(
        episodes=done,
        falls=term * done,
        ret=done * ret,
        length=done * length,
        **{f"c/{n}": done * comp_sums[n] for n in names},
        step_reward=total,
        **{f"s/{n}": comps[n] for n in names},
    )
    acc = {name: acc[name] + value for name, value in step_stats.items()}
    keep = 1.0 - done
    ep = EpisodeAccumulator(
        ret=ret * keep, length=length * keep, components={n: comp_sums[n] * keep for n in names}
    )
    rec = _Step(
        obs=env_state.obs,
        privileged_obs=env_state.privileged_obs,
        action=action,
        reward=total - cfg.termination_penalty * term,
        terminated=term,
        done=done,
        next_privileged_obs=nxt.final_privileged_obs,
    )
    data = (
        _dataset_rows(cfg, s, env_state, env_action, nxt, total, done, term) if cfg.dataset.collect else None
    )
    return (nxt, ep, acc), (rec, data)


def collect(setup: Setup, env, s: TrainState, table, key) -> Rollout:
    """Roll out cfg.unroll_length steps of candidate s's envs (reward: its reward fn)."""
    cfg, names = setup.cfg, setup.names
    zeros = jnp.zeros((cfg.num_envs,), jnp.float32)
    acc0 = {
        name: zeros
        for name in (
            "episodes",
            "falls",
            "ret",
            "length",
            "step_reward",
            *(f"c/{n}" for n in names),
            *(f"s/{n}" for n in names),
        )
    }
    step = functools.partial(_env_step, setup, env, s, table)
    (env_state, episode, acc), (traj, data) = jax.lax.scan(
        step, (s.env_state, s.episode, acc0), jax.random.split(key, cfg.unroll_length)
    )
    return Rollout(
        env_state=env_state,
        episode=episode,
        sums={name: value.sum() for name, value in acc.items()},
        traj=traj,
        data=data,
    )


def normalizers(setup: Setup, s: TrainState, traj: _Step) -> tuple[NormalizerState, NormalizerState]:
    """The actor's and the critic's input statistics with this rollout's observations (kept where frozen)."""
    cfg = setup.cfg
    obs_norm, priv_norm = s.obs_norm, s.priv_norm
    if cfg.normalize_obs:
        obs_norm = where_tree(
            s.freeze_obs_norm, obs_norm, update_normalizer(obs_norm, traj.obs, cfg.normalizer_max_count)
        )
        priv_norm = where_tree(
            s.freeze_priv_norm,
            priv_norm,
            update_normalizer(priv_norm, traj.privileged_obs, cfg.normalizer_max_count),
        )
    return obs_norm, priv_norm


def advantages(
    setup: Setup, s: TrainState, traj: _Step, obs_norm: NormalizerState, priv_norm: NormalizerState
) -> SGDBatch:
    """GAE (truncations bootstrap from the pre-reset successor) and the flat PPO batch.

    Old log-probs use the updated statistics (`normalizers`), so the first ratio is 1.
    """
    cfg = setup.cfg
    actor, critic, norm = setup.actor, setup.critic, setup.norm
    obs_n = norm(obs_norm, traj.obs)
    priv_n = norm(priv_norm, traj.privileged_obs)
    old_mean, old_log_std = actor.apply(s.params["actor"], obs_n)
    old_log_prob = gaussian_log_prob(old_mean, old_log_std, traj.action)
    values = critic.apply(s.params["critic"], priv_n)
    next_values = critic.apply(s.params["critic"], norm(priv_norm, traj.next_privileged_obs))
    adv, target = compute_gae(
        traj.reward, values, next_values, traj.terminated, traj.done, cfg.gamma, cfg.gae_lambda
    )
    if cfg.anchor != "none":
        anchor_mean, anchor_log_std = actor.apply(s.anchor.actor_params, norm(s.anchor.obs_norm, traj.obs))
    else:
        anchor_mean, anchor_log_std = jnp.zeros_like(old_mean), jnp.zeros_like(old_log_std)
    flat = lambda x: x.reshape(cfg.batch_size, *x.shape[2:])  # noqa: E731
    samples = PPOBatch(
        obs=flat(obs_n),
        privileged_obs=flat(priv_n),
        action=flat(traj.action),
        old_log_prob=flat(old_log_prob),
        old_mean=flat(old_mean),
        old_value=flat(values),
        advantage=flat(adv),
        target=flat(target),
        anchor_mean=flat(anchor_mean),
    )
    return SGDBatch(
        samples=samples, old_log_std=old_log_std, anchor_log_std=anchor_log_std, values=values, advantage=adv
    )


def _start_lr(cfg: PPOConfig, s: TrainState) -> jax.Array:
    """The learning rate this iteration starts from (the linear schedule's, else the carried one)."""
    if cfg.lr_schedule == "linear":
        return cfg.learning_rate * jnp.maximum(
            1.0 - s.iteration / cfg.num_iterations, cfg.lr_min / cfg.learning_rate
        )
    return s.lr


def _minibatch_step(setup: Setup, sgd: SGDBatch, warm_up, actor_weight, carry, mb: PPOBatch):
    """One Adam step on a minibatch; the adaptive schedule moves the lr by the step's KL."""
    cfg = setup.cfg
    params, opt_state, lr = carry
    (_, aux), grads = jax.value_and_grad(ppo_loss, has_aux=True)(
        params, mb, setup.actor, setup.critic, cfg, sgd.old_log_std, sgd.anchor_log_std, actor_weight
    )
    if cfg.lr_schedule == "adaptive":
        kl = aux["kl"]
        adapted = jnp.where(
            kl > 2.0 * cfg.desired_kl, lr / 1.5, jnp.where(kl < 0.5 * cfg.desired_kl, lr * 1.5, lr)
        )
        lr = jnp.where(warm_up, lr, jnp.clip(adapted, cfg.lr_min, cfg.lr_max))
    updates, opt_state = setup.tx.update(grads, opt_state, params)
    params = optax.apply_updates(params, jax.tree.map(lambda u: -lr * u, updates))
    aux = dict(aux, grad_norm=optax.tree.norm(grads))
    return (params, opt_state, lr), aux


def update(setup: Setup, s: TrainState, sgd: SGDBatch, key) -> tuple[dict, Any, jax.Array, dict]:
    """cfg.num_epochs passes of cfg.num_minibatches Adam steps over the batch, from s's params;
    during the value warm-up only the critic learns and the lr stays.

    Returns (params, opt_state, lr, loss diagnostics averaged over all minibatches).
    """
    cfg = setup.cfg
    warm_up = s.iteration < cfg.value_warmup_iters
    actor_weight = jnp.where(warm_up, 0.0, 1.0)
    lr0 = _start_lr(cfg, s)
    step = functools.partial(_minibatch_step, setup, sgd, warm_up, actor_weight)

    def epoch(carry, k):
        perm = jax.random.permutation(k, cfg.batch_size)
        mbs = jax.tree.map(lambda x: x[perm].reshape(cfg.num_minibatches, -1, *x.shape[1:]), sgd.samples)
        return jax.lax.scan(step, carry, mbs)

    (params, opt_state, lr), aux = jax.lax.scan(
        epoch, (s.params, s.opt_state, lr0), jax.random.split(key, cfg.num_epochs)
    )
    return params, opt_state, lr, jax.tree.map(jnp.mean, aux)


def metrics(setup: Setup, sums: dict, sgd: SGDBatch, lr, aux: dict) -> dict:
    """This iteration's numbers: per finished episode, per env step, and the loss diagnostics."""
    names = setup.names
    n_ep = sums["episodes"].sum()
    per_ep = lambda x: x.sum() / jnp.maximum(n_ep, 1.0)  # noqa: E731
    n_steps = float(setup.cfg.batch_size)
    return dict(
        episode_return=per_ep(sums["ret"]),
        episode_length=per_ep(sums["length"]),
        episodes=n_ep,
        falls=sums["falls"].sum(),
        fall_rate=sums["falls"].sum() / jnp.maximum(n_ep, 1.0),
        step_reward=sums["step_reward"].sum() / n_steps,
        **{f"episode_reward/{n}": per_ep(sums[f"c/{n}"]) for n in names},
        **{f"reward/{n}": sums[f"s/{n}"].sum() / n_steps for n in names},
        value_mean=sgd.values.mean(),
        advantage_std=sgd.advantage.std(),
        lr=lr,
        **aux,
    )


def nan_guard(s: TrainState, new: TrainState, sums: dict, aux: dict) -> tuple[TrainState, dict]:
    """Keep `new` only while the candidate is alive and its reward, loss and params are finite;
    otherwise freeze it at `s` (its last good values) for good. Counts the iteration either way."""
    bad_reward = ~jnp.isfinite(sums["step_reward"].sum())
    bad_loss = ~(jnp.isfinite(aux["loss"]) & all_finite(new.params))
    ok = ~bad_reward & ~bad_loss
    keep = s.alive & ok
    out = where_tree(keep, new, s).replace(iteration=s.iteration + 1, alive=keep)
    return out, dict(
        alive=keep.astype(jnp.float32),
        nan_reward=(s.alive & bad_reward).astype(jnp.float32),
        nan_loss=(s.alive & bad_loss).astype(jnp.float32),
        iteration=(s.iteration + 1).astype(jnp.float32),
    )


def iteration(setup: Setup, env, s: TrainState, table) -> tuple[TrainState, dict, Dataset | None]:
    """One PPO iteration of one candidate: collect, normalizers, advantages, update, metrics, NaN guard."""
    key, k_roll, k_sgd = jax.random.split(s.key, 3)
    roll = collect(setup, env, s, table, k_roll)
    obs_norm, priv_norm = normalizers(setup, s, roll.traj)
    sgd = advantages(setup, s, roll.traj, obs_norm, priv_norm)
    params, opt_state, lr, aux = update(setup, s, sgd, k_sgd)
    stats = metrics(setup, roll.sums, sgd, lr, aux)
    new = s.replace(
        params=params,
        opt_state=opt_state,
        lr=lr,
        obs_norm=obs_norm,
        priv_norm=priv_norm,
        env_state=roll.env_state,
        episode=roll.episode,
        key=key,
    )
    out, health = nan_guard(s, new, roll.sums, aux)
    return out, {**stats, **health}, roll.data


def _collected_shape(setup: Setup, state: TrainState) -> Dataset:
    """Shapes of one iteration's dataset rows [K, T, M, ...], from the rows of a step built on the
    envs' current state: the scan needs them for its carry, and `jax.eval_shape` of a whole
    iteration would trace the physics once more only to learn them (seconds of Python)."""
    cfg = setup.cfg

    def rows(s: TrainState) -> Dataset:
        es = s.env_state  # a step's successor has the same structure (the scan carries it)
        envs = es.obs.shape[:-1]
        zeros = jnp.zeros(envs, jnp.float32)
        action = jnp.zeros((*envs, setup.action_size), jnp.float32)
        one = _dataset_rows(cfg, s, es, action, es, zeros, zeros, zeros)
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (cfg.unroll_length, *x.shape)), one)

    return jax.eval_shape(jax.vmap(rows), state)


def chunk(setup: Setup, env, state: TrainState, table) -> tuple[TrainState, dict, Dataset | None]:
    """cfg.chunk_iters iterations of the whole population (vmapped over K): (state, metrics
    {name: [chunk_iters, K]}, the dataset rows of every cfg.dataset.every-th iteration [G, K, T, M] or None)."""
    cfg = setup.cfg
    pop_iteration = jax.vmap(functools.partial(iteration, setup), in_axes=(None, 0, None))
    if not cfg.dataset.collect:

        def body(st, _):
            st, m, _ = pop_iteration(env, st, table)
            return st, m

        state, stats = jax.lax.scan(body, _strong(state), None, length=cfg.chunk_iters)
        return _strong(state), stats, None

    every = cfg.dataset.every
    empty = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), _collected_shape(setup, state))

    def inner(carry, _):
        st, _last = carry
        st, m, data = pop_iteration(env, st, table)
        return (st, data), m

    def group(st, _):
        (st, data), m = jax.lax.scan(inner, (st, empty), None, length=every)
        return st, (m, data)

    state, (stats, data) = jax.lax.scan(group, _strong(state), None, length=cfg.chunk_iters // every)
    state = _strong(state)
    # metrics [G, every, K] -> [chunk_iters, K]; data is already [G, K, T, M, ...].
    stats = jax.tree.map(lambda x: x.reshape(cfg.chunk_iters, *x.shape[2:]), stats)
    return state, stats, data


# --- make_train: the pieces composed -----------------------------------------------------------


def make_train(
    cfg: PPOConfig, env: Any, reward_fns: Sequence[RewardFn] | RewardFn, env_spec: EnvSpec | Any = None
) -> Trainer:
    """Build the population trainer for K = len(reward_fns) candidates (one reward fn each).

    reward_fns: callables s -> (total [N], {name: [N]}) on a batched RewardState (dt included),
      e.g. rewards.compile_reward(source) results; or one such callable (K = 1); or a
      rewards.StackedReward. The PPO reward is total - cfg.termination_penalty * terminated.
    env_spec: EnvSpec or env module (default: maroesl_jax.env.go2).
    """
    if hasattr(reward_fns, "fns") and hasattr(reward_fns, "component_names"):  # a rewards.StackedReward
        reward_fns = list(reward_fns.fns)
    elif callable(reward_fns) and not isinstance(reward_fns, (list, tuple)):
        reward_fns = [reward_fns]
    reward_fns = list(reward_fns)
    env_spec = _env_spec(env_spec)
    num_k = len(reward_fns)
    mesh = candidate_mesh(cfg.devices, num_k)
    reward, names = stack_reward_fns(reward_fns)
    constants = jnp.asarray(reward_constant_table(reward, num_k))
    n_act = env_spec.action_size
    setup = Setup(
        cfg=cfg,
        reward=reward,
        names=names,
        actor=make_actor(cfg.network, n_act),
        critic=make_critic(cfg.network),
        tx=optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.scale_by_adam()),
        reset=jax.vmap(env_spec.reset, in_axes=(None, 0, None)),
        step=jax.vmap(env_spec.step, in_axes=(None, 0, 0)),
        num_candidates=num_k,
        obs_size=int(env_spec.obs_size(env)),
        privileged_obs_size=int(env_spec.privileged_obs_size(env)),
        action_size=n_act,
    )
    init = functools.partial(init_population, setup)
    run_chunk = functools.partial(chunk, setup)
    donate = (1,) if cfg.donate_state else ()
    sizes = dict(
        num_candidates=num_k,
        component_names=names,
        obs_size=setup.obs_size,
        privileged_obs_size=setup.privileged_obs_size,
        action_size=n_act,
    )
    if mesh is None:
        return Trainer(
            cfg=cfg,
            env=env,
            spec=env_spec,
            **sizes,
            _init=jax.jit(init),
            _chunk=jax.jit(run_chunk, donate_argnums=donate),
            reward_constants=constants,
        )

    # Several devices: each runs `chunk` on its K / n candidates (no communication); the small
    # metrics are gathered to every device so any process can read them.
    k_spec, data_spec = candidate_spec(0), candidate_spec(1)
    local_chunk = map_candidates(
        run_chunk, mesh, in_specs=(P(), k_spec, P()), out_specs=(k_spec, data_spec, data_spec)
    )

    def mesh_chunk(env, state, table):
        state, stats, data = local_chunk(env, state, table)
        return state, jax.lax.with_sharding_constraint(stats, replicated(mesh)), data

    return Trainer(
        cfg=cfg,
        env=env,
        spec=env_spec,
        **sizes,
        mesh=mesh,
        _mesh_env=replicate(env, mesh),
        reward_constants=replicate(constants, mesh),
        _init=jax.jit(init, out_shardings=candidate_sharding(mesh)),
        _chunk=jax.jit(mesh_chunk, donate_argnums=donate),
    )
