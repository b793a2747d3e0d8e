"""IQL learners for K reward candidates, trained in lockstep as one jitted program.

    learner = make_learner(cfg, obs_size, privileged_obs_size, action_size)
    result = train(learner, data, key)                   # data: DeviceData with K reward rows
    policy = learner.policy(result.states, stats, k)     # candidate k as a ppo Policy

`update_step(state, batch) -> (state, metrics)` is one gradient step of ONE learner, in the
paper's order: (1) V by expectile regression towards the target twin Q's minimum;
(2) actor by AWR with advantages from the *new* V; (3) Q towards r + gamma * mask * V_new(s');
(4) Polyak update of the target Q. (2) and (3) read the pre-step actor and Q, so they are
independent. The step is deterministic given the batch; the randomness is in the minibatch
draw, done by the chunk around it.

`make_chunk` / `train_chunk(states, data, key)` vmaps update_step over the candidate axis and scans it over
cfg.chunk_steps gradient steps. Minibatch indices are shared by default: each step draws one
index set, gathers obs / privileged obs / actions / next obs once for all K and only the
reward rows per candidate (K times less gather traffic, and every candidate sees the same data
in the same order, so their differences come from the rewards alone). With
cfg.shared_indices=False each candidate draws from its own key. A candidate whose losses or
params become non-finite is frozen at its state before that chunk (`alive` False) while the
others go on. The Python loop `train` drives the chunks with a progress bar.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import PartitionSpec as P

from maroesl_jax import progress as progress_lines
from maroesl_jax.iql.config import IQLConfig
from maroesl_jax.iql.data import DataStats, DeviceData
from maroesl_jax.iql.losses import actor_loss, awr_weights, q_loss, td_target, value_loss
from maroesl_jax.iql.networks import IQLNetworks, make_networks
from maroesl_jax.ppo.networks import Policy
from maroesl_jax.sharding import (
    candidate_mesh,
    candidate_sharding,
    candidate_spec,
    check_divisible,
    map_candidates,
    replicate,
    replicated,
    shard_candidates,
)
from maroesl_jax.treeutil import abstract_on_first_device, all_finite, on_first_device, raw_key, where_tree


@struct.dataclass
class IQLState:
    """One learner; with a leading candidate axis [K, ...] on every leaf when stacked.

    actor / q / q_target / v: params ({"params": ...} trees); *_opt: their Adam states (the
    actor's holds the cosine schedule's step count); key: uint32[2], this candidate's
    minibatch key (used when indices are not shared); step: int32 gradient steps done;
    alive: False once a NaN/inf stopped the candidate.
    """

    actor: Any
    q: Any
    q_target: Any
    v: Any
    actor_opt: Any
    q_opt: Any
    v_opt: Any
    key: jax.Array
    step: jax.Array
    alive: jax.Array


@struct.dataclass
class Batch:
    """B transitions: obs [B, obs] and privileged_obs / next_privileged_obs [B, priv], normalized;
    action [B, A]; reward [B] (normalized); mask [B] = 1 - terminated."""

    obs: jax.Array
    privileged_obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_privileged_obs: jax.Array
    mask: jax.Array


def stack_states(states: list[IQLState]) -> IQLState:
    """K single-learner states -> one stacked state [K, ...]."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def select_states(states: IQLState, candidates) -> IQLState:
    """Candidates `candidates` (an int list/array) of a stacked state, still stacked."""
    idx = jnp.asarray(np.asarray(candidates, dtype=np.int32))
    return jax.tree.map(lambda x: x[idx], states)


def unstack_state(states: IQLState, k: int) -> IQLState:
    """Candidate k of a stacked state, without the candidate axis."""
    return jax.tree.map(lambda x: x[k], states)


@dataclasses.dataclass(frozen=True)
class Optimizers:
    """Adam for each network; the actor's learning rate follows the cosine schedule."""

    actor: optax.GradientTransformation
    q: optax.GradientTransformation
    v: optax.GradientTransformation


def make_optimizers(cfg: IQLConfig) -> Optimizers:
    actor_lr = (
        optax.cosine_decay_schedule(cfg.actor_lr, cfg.num_steps) if cfg.actor_cosine_decay else cfg.actor_lr
    )
    return Optimizers(actor=optax.adam(actor_lr), q=optax.adam(cfg.q_lr), v=optax.adam(cfg.value_lr))


def init_one(nets: IQLNetworks, txs: Optimizers, key: jax.Array) -> IQLState:
    """A fresh learner (not stacked). The target Q starts equal to Q."""
    k_params, k_batch = jax.random.split(raw_key(key))
    p = nets.init(k_params)
    return IQLState(
        actor=p["actor"],
        q=p["q"],
        q_target=jax.tree.map(jnp.copy, p["q"]),
        v=p["v"],
        actor_opt=txs.actor.init(p["actor"]),
        q_opt=txs.q.init(p["q"]),
        v_opt=txs.v.init(p["v"]),
        key=k_batch,
        step=jnp.zeros((), jnp.int32),
        alive=jnp.asarray(True),
    )


def _clip_log_std(actor_params, lo: float, hi: float):
    inner = dict(actor_params["params"])
    inner["log_std"] = jnp.clip(inner["log_std"], lo, hi)
    return {**actor_params, "params": inner}


def update_step(
    cfg: IQLConfig, nets: IQLNetworks, txs: Optimizers, state: IQLState, batch: Batch
) -> tuple[IQLState, dict]:
    """One IQL step of one learner (value -> actor and Q with the new value -> Polyak target)."""
    qt1, qt2 = nets.q.apply(state.q_target, batch.privileged_obs, batch.action)
    qt_min = jnp.minimum(qt1, qt2)

    # (1) V: expectile regression towards min target Q at the dataset action.
    (_, v_aux), v_grads = jax.value_and_grad(value_loss, has_aux=True)(
        state.v, nets.v.apply, batch.privileged_obs, qt_min, cfg.expectile
    )
    v_updates, v_opt = txs.v.update(v_grads, state.v_opt, state.v)
    v_new = optax.apply_updates(state.v, v_updates)

    # (2) Actor: advantage-weighted regression; advantages from the updated V.
    advantage = qt_min - nets.v.apply(v_new, batch.privileged_obs)
    weights = awr_weights(advantage, cfg.beta, cfg.max_weight)
    (_, a_aux), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(
        state.actor, nets.actor.apply, batch.obs, batch.action, weights
    )
    a_updates, actor_opt = txs.actor.update(a_grads, state.actor_opt, state.actor)
    # Keep the log-std parameter itself in bounds, so the exported actor is the one trained.
    actor = _clip_log_std(optax.apply_updates(state.actor, a_updates), cfg.log_std_min, cfg.log_std_max)

    # (3) Q: TD target from the updated V at s'; mask = 0 only on falls (truncations bootstrap).
    target = td_target(batch.reward, batch.mask, nets.v.apply(v_new, batch.next_privileged_obs), cfg.gamma)
    (_, q_aux), q_grads = jax.value_and_grad(q_loss, has_aux=True)(
        state.q, nets.q.apply, batch.privileged_obs, batch.action, target
    )
    q_updates, q_opt = txs.q.update(q_grads, state.q_opt, state.q)
    q_new = optax.apply_updates(state.q, q_updates)

    # (4) Target Q follows the updated Q.
    q_target = jax.tree.map(lambda t, o: (1.0 - cfg.tau) * t + cfg.tau * o, state.q_target, q_new)

    metrics = dict(
        **v_aux,
        **a_aux,
        **q_aux,
        advantage=jnp.mean(advantage),
        weight=jnp.mean(weights),
        weight_clipped=jnp.mean((weights >= cfg.max_weight * (1.0 - 1e-6)).astype(jnp.float32)),
    )
    new = state.replace(
        actor=actor,
        q=q_new,
        q_target=q_target,
        v=v_new,
        actor_opt=actor_opt,
        q_opt=q_opt,
        v_opt=v_opt,
        step=state.step + 1,
    )
    return new, metrics


def make_chunk(cfg: IQLConfig, step: Callable[[IQLState, Batch], tuple[IQLState, dict]]):
    """chunk(states [K], data, key) -> (states, {name: [K]}): `step` vmapped over K, scanned."""

    def chunk(states: IQLState, data: DeviceData, key: jax.Array):
        n = data.valid  # traced: padded datasets of any length share the program (DeviceData.padded)
        bsz = cfg.batch_size

        def shared_step(st, k):
            idx = jax.random.randint(k, (bsz,), 0, n)
            obs, priv, act = data.obs[idx], data.privileged_obs[idx], data.action[idx]
            next_priv, mask = data.next_privileged_obs[idx], data.mask[idx]

            def one(s, reward):
                return step(
                    s,
                    Batch(
                        obs=obs,
                        privileged_obs=priv,
                        action=act,
                        reward=reward,
                        next_privileged_obs=next_priv,
                        mask=mask,
                    ),
                )

            return jax.vmap(one)(st, data.rewards[:, idx])

        def independent_step(st, _):
            split = jax.vmap(jax.random.split)(st.key)  # [K, 2, 2]
            idx = jax.vmap(lambda kk: jax.random.randint(kk, (bsz,), 0, n))(split[:, 1])  # [K, B]
            batch = Batch(
                obs=data.obs[idx],
                privileged_obs=data.privileged_obs[idx],
                action=data.action[idx],
                reward=jnp.take_along_axis(data.rewards, idx, axis=1),
                next_privileged_obs=data.next_privileged_obs[idx],
                mask=data.mask[idx],
            )
            return jax.vmap(step)(st.replace(key=split[:, 0]), batch)

        step_fn = shared_step if cfg.shared_indices else independent_step
        new, metrics = jax.lax.scan(
            step_fn,
            states,
            jax.random.split(key, cfg.chunk_steps),
            unroll=min(cfg.scan_unroll, cfg.chunk_steps),
        )
        metrics = jax.tree.map(lambda x: jnp.mean(x, axis=0), metrics)  # [K]
        finite = jnp.stack([jnp.isfinite(metrics[n]) for n in ("v_loss", "q_loss", "actor_loss")]).all(axis=0)
        ok = finite & jax.vmap(all_finite)(dict(actor=new.actor, q=new.q, v=new.v))
        keep = states.alive & ok
        out = jax.vmap(where_tree)(keep, new, states).replace(alive=keep)
        metrics.update(alive=keep.astype(jnp.float32), nonfinite=(states.alive & ~ok).astype(jnp.float32))
        return out, metrics

    return chunk


@dataclasses.dataclass(frozen=True, eq=False)
class IQLLearner:
    """The pieces of one IQL setup, built by `make_learner` (see the module docstring).

    init(keys [K]) -> IQLState [K]; update_step(state, batch) -> (state, metrics) for one
    learner (pure, unjitted); train_chunk(states, data, key) -> (states, {name: [K]}) jitted.
    mesh: the candidate mesh when cfg.devices is set (states split over K, the dataset copied to
    every device but its reward rows split over K, metrics replicated), else None.
    """

    cfg: IQLConfig
    nets: IQLNetworks
    txs: Optimizers = dataclasses.field(repr=False)
    _init: Callable = dataclasses.field(repr=False)
    _chunk: Callable = dataclasses.field(repr=False)
    mesh: Any = None

    def init_one(self, key: jax.Array) -> IQLState:
        return init_one(self.nets, self.txs, key)

    def init(self, keys: jax.Array, actor: Any = None) -> IQLState:
        """Stacked learners [K, ...], one per key (keys: [K] PRNG keys, e.g. jax.random.split(key, K)).
        actor: one actor's params that every learner starts from (cfg.actor_init "phase1"; see
        export.actor_for_obs_norm), with a fresh optimizer state; None: fresh weights."""
        keys = raw_key(keys)
        if keys.ndim != 2:
            raise ValueError(
                f"IQLLearner.init takes one key per candidate, shape [K, 2]; got {keys.shape}. "
                "Use jax.random.split(key, K)."
            )
        check_divisible(int(keys.shape[0]), self.mesh)
        states = self._init(keys if self.mesh is not None else on_first_device(keys))
        if actor is not None:
            k = int(keys.shape[0])
            stacked = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (k, *np.shape(x))), actor)
            states = states.replace(actor=stacked, actor_opt=jax.vmap(self.txs.actor.init)(stacked))
        # A real copy, made outside jit: donated chunks must never see q and q_target share a buffer.
        return states.replace(q_target=jax.tree.map(lambda x: jnp.array(x, copy=True), states.q_target))

    def update_step(self, state: IQLState, batch: Batch) -> tuple[IQLState, dict]:
        """One IQL step of one learner (see `update_step`)."""
        return update_step(self.cfg, self.nets, self.txs, state, batch)

    def train_chunk(self, states: IQLState, data: DeviceData, key: jax.Array) -> tuple[IQLState, dict]:
        """cfg.chunk_steps steps of all K learners. metrics: {name: [K]} means over the chunk."""
        k_states = int(states.step.shape[0])
        if data.num_candidates != k_states:
            raise ValueError(
                f"the data has {data.num_candidates} reward rows but the state has {k_states} "
                "candidates; use data.select([...]) or init one learner per reward row"
            )
        data = data.with_valid()
        if self.mesh is not None:
            check_divisible(k_states, self.mesh)
            states, data = shard_candidates(states, self.mesh), self.place_data(data)
            return self._chunk(states, data, raw_key(key))
        # Committed to the device, as `precompile` lowers for: an uncommitted input lowers to
        # another program text, which would miss the program built ahead.
        return self._chunk(*on_first_device((states, data, raw_key(key))))

    def precompile(self, rows: int, k: int) -> None:
        """Build init's and the chunk's programs for K learners on a dataset of `rows` rows
        (DeviceData.padded) without running them, so that JAX's persistent compilation cache holds
        them when a learner of the same setup first trains: before the dataset exists."""
        for lowered in self.lower_ahead(rows, k):
            lowered.compile()

    def lower_ahead(self, rows: int, k: int) -> list:
        """The lowered (jax.stages.Lowered) programs that `precompile` compiles."""
        if self.mesh is not None:
            raise NotImplementedError("precompile covers one device (cfg.devices None)")
        keys = raw_key(jax.random.split(jax.random.PRNGKey(0), k))
        init = self._init.lower(abstract_on_first_device(keys))
        states = abstract_on_first_device(jax.eval_shape(self._init, keys))  # init: the same shapes
        n = self.nets

        def rows_of(*shape):
            return jax.ShapeDtypeStruct(shape, jnp.float32)

        data = DeviceData(
            obs=rows_of(rows, n.obs_size),
            privileged_obs=rows_of(rows, n.privileged_obs_size),
            action=rows_of(rows, n.action_size),
            next_privileged_obs=rows_of(rows, n.privileged_obs_size),
            mask=rows_of(rows),
            rewards=rows_of(k, rows),
            valid=jax.ShapeDtypeStruct((), jnp.int32),
        )
        key = raw_key(jax.random.PRNGKey(0))
        return [
            init,
            self._chunk.lower(states, abstract_on_first_device(data), abstract_on_first_device(key)),
        ]

    def place_data(self, data: DeviceData) -> DeviceData:
        """The dataset as the chunks read it: with a mesh, a full copy per device and the reward
        rows [K, N] split over K (done once by `train`; already placed data is not copied again)."""
        data = data.with_valid()
        if self.mesh is None:
            return on_first_device(data)
        check_divisible(data.num_candidates, self.mesh)
        return replicate(data, self.mesh).replace(rewards=shard_candidates(data.rewards, self.mesh))

    def policy(self, states: IQLState, stats: DataStats, k: int = 0) -> Policy:
        """Candidate k's actor with the dataset's obs normalizer: a ppo Policy, as PPO builds it."""
        actor = jax.tree.map(lambda x: x[k], states.actor)
        return Policy(
            actor_params=actor,
            obs_norm=stats.obs_norm,
            net=self.cfg.network,
            action_size=self.nets.action_size,
        )


def make_learner(cfg: IQLConfig, obs_size: int, privileged_obs_size: int, action_size: int) -> IQLLearner:
    """Networks, optimizers and the jitted init/chunk of one IQL setup."""
    nets = make_networks(cfg, obs_size, privileged_obs_size, action_size)
    txs = make_optimizers(cfg)
    step = functools.partial(update_step, cfg, nets, txs)
    init = jax.vmap(functools.partial(init_one, nets, txs))
    chunk = make_chunk(cfg, step)
    donate = (0,) if cfg.donate_state else ()
    mesh = candidate_mesh(cfg.devices)
    if mesh is None:
        return IQLLearner(
            cfg=cfg, nets=nets, txs=txs, _init=jax.jit(init), _chunk=jax.jit(chunk, donate_argnums=donate)
        )

    # Several devices: each runs the chunk on its K / n learners and reward rows; the minibatch
    # key is replicated, so with shared indices every device draws the single-device indices.
    k_spec = candidate_spec(0)
    data_spec = DeviceData(
        obs=P(), privileged_obs=P(), action=P(), next_privileged_obs=P(), mask=P(), rewards=k_spec, valid=P()
    )
    local_chunk = map_candidates(chunk, mesh, in_specs=(k_spec, data_spec, P()), out_specs=(k_spec, k_spec))

    def mesh_chunk(states, data, key):
        states, metrics = local_chunk(states, data, key)
        return states, jax.lax.with_sharding_constraint(metrics, replicated(mesh))

    return IQLLearner(
        cfg=cfg,
        nets=nets,
        txs=txs,
        mesh=mesh,
        _init=jax.jit(init, out_shardings=candidate_sharding(mesh)),
        _chunk=jax.jit(mesh_chunk, donate_argnums=donate),
    )


# --- the Python loop ---------------------------------------------------------------------------------


@dataclasses.dataclass
class IQLResult:
    """Outcome of `train`.

    states: final IQLState [K, ...]; history: {metric: [chunks, K]} chunk means;
    steps: gradient steps per candidate; train_s: wall time of all chunks (compile included);
    first_chunk_s: the first chunk (holds the compile); steps_per_s: gradient steps per second of
    the whole population after the first chunk (None with a single chunk); stopped: candidates
    frozen by NaN/inf.
    """

    states: IQLState
    history: dict[str, np.ndarray]
    steps: int
    train_s: float
    first_chunk_s: float
    steps_per_s: float | None
    stopped: list[int]

    def final_metrics(self) -> dict[str, list[float]]:
        return {n: [float(x) for x in v[-1]] for n, v in self.history.items()}


def _postfix(metrics: dict[str, np.ndarray]) -> str:
    def fmt(name):
        return " ".join(f"{x:.3g}" for x in metrics[name])

    return f"q [{fmt('q_loss')}] v [{fmt('v_loss')}] actor [{fmt('actor_loss')}]"


def _announce_compile(learner: IQLLearner, data: DeviceData, progress: bool) -> progress_lines.waiting | None:
    """The waiting line shown until the first chunk (with its compile) is done; None without progress."""
    cfg = learner.cfg
    if not progress:
        return None
    return progress_lines.waiting(
        f"[iql] compiling the IQL program (K={data.num_candidates}, batch "
        f"{cfg.batch_size}) and running its first {cfg.chunk_steps} steps"
    )


def _prepare(
    learner: IQLLearner,
    data: DeviceData,
    k_init: jax.Array,
    states: IQLState | None,
    wait: progress_lines.waiting | None,
    init_actor: Any = None,
) -> tuple[DeviceData, IQLState, int]:
    """The placed data, the starting states and their step count; an error closes the waiting line."""
    cfg = learner.cfg
    try:
        data = learner.place_data(data)  # once, not per chunk
        if states is None:
            states = learner.init(jax.random.split(k_init, data.num_candidates), actor=init_actor)
        start = int(np.asarray(states.step).max())
        if start % cfg.chunk_steps:
            raise ValueError(
                f"the given states have done {start} steps, not a multiple of chunk_steps={cfg.chunk_steps}"
            )
    except BaseException:
        if wait is not None:
            wait.done()
        raise
    return data, states, start


def _note_stopped(
    metrics: dict[str, np.ndarray], alive: np.ndarray, steps: int, stopped: list[int]
) -> np.ndarray:
    """Record (in `stopped`) and report the candidates this chunk froze on NaN/inf; the new alive flags."""
    for k in np.flatnonzero(alive & (metrics["alive"] == 0)):
        stopped.append(int(k))
        print(
            f"[iql] candidate {k}: losses or parameters became NaN/inf in the chunk ending at step {steps}; "
            "it keeps its state from before that chunk and stops training. The others go on. "
            "Check its reward scale (DataStats.reward_summary).",
            file=sys.stderr,
            flush=True,
        )
    return metrics["alive"] > 0


def train(
    learner: IQLLearner,
    data: DeviceData,
    key: jax.Array,
    states: IQLState | None = None,
    progress: bool = True,
    on_chunk: Callable[[int, dict, IQLState], None] | None = None,
    init_actor: Any = None,
) -> IQLResult:
    """Train K = data.num_candidates learners for cfg.num_steps gradient steps.

    key: split into an init key (learners: jax.random.split(init_key, K), when `states` is None)
    and a sample key (chunk c draws its minibatches from fold_in(sample_key, c)). So candidate k's
    run depends only on its own init key and the sample key, not on which other candidates
    train beside it.
    states: start from these (e.g. a previous result's states, or learner.init(keys)).
    on_chunk(steps_done, metrics {name: [K]}, states) runs after every chunk.
    init_actor: the actor params every learner starts from when `states` is None (IQLLearner.init).
    """
    cfg = learner.cfg
    k_init, k_sample = jax.random.split(raw_key(key))
    # Said before the init: placing the data and compiling the init take seconds of their own.
    wait = _announce_compile(learner, data, progress)
    data, states, start = _prepare(learner, data, k_init, states, wait, init_actor)
    if wait is not None and start >= cfg.num_steps:
        wait.done()
        wait = None
    history: list[dict] = []
    stopped: list[int] = []
    alive = np.asarray(states.alive).copy()
    bar = progress_lines.Bar(f"[iql] K={data.num_candidates}", cfg.num_steps, start) if progress else None
    train_s, first_s, timed_s, timed_steps = 0.0, None, 0.0, 0
    steps = start
    try:
        while steps < cfg.num_steps:
            t0 = time.perf_counter()
            states, metrics = learner.train_chunk(
                states, data, jax.random.fold_in(k_sample, steps // cfg.chunk_steps)
            )
            metrics = {n: np.asarray(v) for n, v in jax.device_get(metrics).items()}
            dt = time.perf_counter() - t0
            train_s += dt
            if wait is not None:
                wait.done()
                wait = None
            if first_s is None:
                first_s = dt  # holds the compile; the steps/s rate leaves it out
            else:
                timed_s += dt
                timed_steps += cfg.chunk_steps
            steps += cfg.chunk_steps
            history.append(metrics)
            alive = _note_stopped(metrics, alive, steps, stopped)
            if bar is not None:
                bar.update(cfg.chunk_steps, note=_postfix(metrics))
            if on_chunk is not None:
                on_chunk(steps, metrics, states)
    finally:
        if wait is not None:
            wait.done()
        if bar is not None:
            bar.close()
    return IQLResult(
        states=states,
        history={n: np.stack([h[n] for h in history]) for n in history[0]} if history else {},
        steps=steps,
        train_s=train_s,
        first_chunk_s=first_s or 0.0,
        steps_per_s=(timed_steps / timed_s) if timed_s > 0 else None,
        stopped=stopped,
    )
