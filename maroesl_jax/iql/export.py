"""Hand-off to phase 3: the chosen IQL candidate as PPO's `WarmStart`.

    warm = warm_start_from_iql(learner, result.states, stats, k)
    save_warm_start("runs/p2/warm_start", warm, metadata={...})
    warm, meta = load_warm_start("runs/p2/warm_start")
    state = ppo_trainer.init(key, warm_start=warm)

What travels, without conversion (the modules are PPO's own):
- policy: the IQL actor params (layout of `ppo.networks.make_actor(cfg.network, A)`) and the
  dataset's obs normalizer; PPO keeps it frozen (freeze_normalizer=True), so the first PPO
  rollout acts exactly as the IQL policy did in phase 2.
- critic_params: IQL's V (layout of `ppo.networks.make_critic(cfg.network)`) with its output
  layer divided by the candidate's reward scale, so it predicts values in PPO's reward units
  (IQL trained on scale * (reward - termination_penalty * fall); values are linear in the
  reward). It is an expectile value of the dataset's behaviour, not V of the IQL policy, so
  PPO's value warm-up iterations (PPOConfig.value_warmup_iters) are still worth running.
- privileged_norm: the dataset's privileged-obs normalizer (the critic's inputs).

On disk: <dir>/policy (ppo.checkpoint.save_policy format, so `load_policy` reads it too),
<dir>/critic (orbax: critic params and privileged normalizer), <dir>/warm_start.json.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from maroesl_jax.iql.data import DataStats
from maroesl_jax.iql.learner import IQLLearner, IQLState
from maroesl_jax.ppo.checkpoint import (
    load_policy,
    read_manifest,
    restore_tree,
    save_policy,
    save_tree,
    start_manifest,
    write_manifest,
)
from maroesl_jax.ppo.networks import Policy
from maroesl_jax.ppo.normalizer import NormalizerState
from maroesl_jax.ppo.train import WarmStart

WARM_START_FORMAT = 1


def value_in_reward_units(v_params: Any, reward_scale: float) -> Any:
    """V params whose output is divided by reward_scale (the output Dense layer's kernel and bias)."""
    if not (math.isfinite(reward_scale) and reward_scale > 0):
        raise ValueError(f"reward_scale must be a positive number, got {reward_scale}")
    inner = dict(v_params["params"])
    if "value" not in inner:
        raise ValueError(
            "V params have no 'value' output layer; they were not built by ppo.networks.make_critic"
        )
    inner["value"] = jax.tree.map(lambda x: x / reward_scale, inner["value"])
    return {**v_params, "params": inner}


def warm_start_from_iql(
    learner: IQLLearner,
    states: IQLState,
    stats: DataStats,
    k: int = 0,
    *,
    min_std: float | None = None,
    freeze_normalizer: bool = True,
) -> WarmStart:
    """Candidate k of a stacked IQL state as a PPO WarmStart (see the module docstring).

    min_std: raise the actor's std to at least this (e.g. 0.1-0.2) when PPO should explore
    more than the IQL fit left it; None keeps IQL's std exactly.
    """
    n = int(np.shape(states.step)[0])
    if not 0 <= k < n:
        raise IndexError(f"candidate {k} is not in the state (K = {n})")
    if len(stats.reward_scale) != n:
        raise ValueError(
            f"stats hold {len(stats.reward_scale)} reward scales for {n} candidates; pass the "
            "DataStats of the same make_device_data call (or stats.select([...]))"
        )
    v = jax.tree.map(lambda x: x[k], states.v)
    critic = value_in_reward_units(v, float(stats.reward_scale[k]))
    warm = WarmStart(
        policy=learner.policy(states, stats, k),
        critic_params=critic,
        privileged_norm=stats.privileged_norm,
        freeze_normalizer=freeze_normalizer,
    )
    return warm if min_std is None else with_min_std(warm, min_std)


def policy_std(policy) -> np.ndarray:
    """The actor's (state-independent) action std per joint."""
    return np.exp(np.asarray(policy.actor_params["params"]["log_std"], dtype=np.float64))


def _with_log_std(warm: WarmStart, fn) -> WarmStart:
    inner = dict(warm.policy.actor_params["params"])
    inner["log_std"] = fn(jnp.asarray(inner["log_std"]))
    return warm.replace(
        policy=warm.policy.replace(actor_params={**warm.policy.actor_params, "params": inner})
    )


def with_min_std(warm: WarmStart, min_std: float) -> WarmStart:
    """The same warm start with the actor's std raised to at least min_std (mean actions unchanged)."""
    if not (isinstance(min_std, (int, float)) and min_std > 0):
        raise ValueError(f"min_std must be a number > 0, got {min_std!r}")
    return _with_log_std(warm, lambda log_std: jnp.maximum(log_std, math.log(min_std)))


def with_max_std(warm: WarmStart, max_std) -> WarmStart:
    """The same warm start with the actor's std lowered to at most max_std (a number, or one per
    joint), mean actions unchanged. Why: IQL fits its std to the dataset's actions, which include
    the first PPO iterations' exploration, so it can hand PPO far more noise than a trained policy has."""
    cap = np.asarray(max_std, dtype=np.float64)
    if not (np.all(np.isfinite(cap)) and np.all(cap > 0)):
        raise ValueError(f"max_std must be > 0 and finite, got {max_std!r}")
    n = np.shape(warm.policy.actor_params["params"]["log_std"])
    if cap.shape not in ((), n):
        raise ValueError(f"max_std must be one number or one per joint {n}, got shape {cap.shape}")
    return _with_log_std(warm, lambda log_std: jnp.minimum(log_std, jnp.log(jnp.asarray(cap, log_std.dtype))))


def _norm_tree(n: NormalizerState) -> dict:
    return {"mean": n.mean, "var": n.var, "count": n.count}


def actor_for_obs_norm(policy: Policy, obs_norm: NormalizerState, eps: float = 1e-4) -> Any:
    """`policy`'s actor params rewritten to act the same on observations normalized by `obs_norm`
    (IQL's dataset statistics) instead of its own running ones: the normalization is affine, so
    the difference folds into the first layer, W' = diag(s2 / s1) W and b' = b + ((m2 - m1) / s1) W.
    Exact wherever neither normalizer clips (at obs_clip standard deviations). eps as in
    ppo.normalizer.normalize."""
    s1 = np.sqrt(np.asarray(policy.obs_norm.var, np.float64) + eps)
    s2 = np.sqrt(np.asarray(obs_norm.var, np.float64) + eps)
    shift = (np.asarray(obs_norm.mean, np.float64) - np.asarray(policy.obs_norm.mean, np.float64)) / s1
    layers = jax.tree.map(np.asarray, policy.actor_params)["params"]
    name = "hidden_0" if "hidden_0" in layers else "mean"  # the layer that reads the observation
    kernel, bias = layers[name]["kernel"], layers[name]["bias"]
    k64 = kernel.astype(np.float64)
    folded = dict(
        kernel=(k64 * (s2 / s1)[:, None]).astype(kernel.dtype),
        bias=(bias.astype(np.float64) + shift @ k64).astype(bias.dtype),
    )
    return {"params": {**layers, name: folded}}


def save_warm_start(path: str, warm: WarmStart, metadata: dict | None = None) -> str:
    """Write a WarmStart to directory `path` (overwriting). Returns the absolute path."""
    path = os.path.abspath(path)
    info_file = start_manifest(path, "warm_start.json")
    save_policy(os.path.join(path, "policy"), warm.policy, metadata=metadata)
    has_critic = warm.critic_params is not None
    has_priv = warm.privileged_norm is not None
    tree = {}
    if has_critic:
        tree["critic_params"] = warm.critic_params
    if has_priv:
        tree["privileged_norm"] = _norm_tree(warm.privileged_norm)
    if tree:
        save_tree(os.path.join(path, "critic"), tree)
    write_manifest(
        info_file,
        dict(
            format=WARM_START_FORMAT,
            has_critic=has_critic,
            has_privileged_norm=has_priv,
            freeze_normalizer=bool(warm.freeze_normalizer),
            user=metadata or {},
        ),
    )
    return path


def load_warm_start(path: str) -> tuple[WarmStart, dict]:
    """(WarmStart, user metadata) from save_warm_start's directory."""
    path = os.path.abspath(path)
    info = read_manifest(
        path, "warm_start.json", WARM_START_FORMAT, "warm start", "maroesl_jax.iql.export.save_warm_start"
    )
    policy, _ = load_policy(os.path.join(path, "policy"))
    critic = priv = None
    if info["has_critic"] or info["has_privileged_norm"]:
        tree = restore_tree(os.path.join(path, "critic"))
        if info["has_critic"]:
            critic = jax.tree.map(np.asarray, tree["critic_params"])
        if info["has_privileged_norm"]:
            priv = NormalizerState(**{k: np.asarray(v) for k, v in tree["privileged_norm"].items()})
    return WarmStart(
        policy=policy,
        critic_params=critic,
        privileged_norm=priv,
        freeze_normalizer=bool(info["freeze_normalizer"]),
    ), info.get("user", {})


def export_candidate(
    path: str,
    learner: IQLLearner,
    states: IQLState,
    stats: DataStats,
    k: int,
    *,
    metadata: dict | None = None,
    min_std: float | None = None,
) -> str:
    """warm_start_from_iql + save_warm_start, with the facts phase 3 needs in the metadata."""
    import dataclasses

    warm = warm_start_from_iql(learner, states, stats, k, min_std=min_std)
    cfg = learner.cfg
    meta = dict(
        candidate=int(k),
        reward_scale=float(stats.reward_scale[k]),
        reward_summary=stats.reward_summary[k],
        gamma=cfg.gamma,
        termination_penalty=cfg.termination_penalty,
        min_std=min_std,
        iql_steps=int(np.asarray(states.step)[k]),
        value_units="PPO reward units: IQL V divided by reward_scale",
        iql=json.loads(json.dumps(dataclasses.asdict(cfg), default=repr)),
        **(metadata or {}),
    )
    return save_warm_start(path, warm, meta)
