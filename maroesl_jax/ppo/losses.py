"""The PPO loss: clipped surrogate, clipped value loss, entropy bonus, optional anchor to a reference policy."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from maroesl_jax.ppo.networks import gaussian_entropy, gaussian_kl, gaussian_log_prob

ANCHORS = ("none", "kl", "bc")


@struct.dataclass
class PPOBatch:
    """A flat batch of rollout samples [B, ...]; observations already normalized."""

    obs: jax.Array  # [B, obs] normalized actor input
    privileged_obs: jax.Array  # [B, priv] normalized critic input
    action: jax.Array  # [B, A] sampled action (before any env clipping)
    old_log_prob: jax.Array  # [B]
    old_mean: jax.Array  # [B, A]
    old_value: jax.Array  # [B]
    advantage: jax.Array  # [B]
    target: jax.Array  # [B] value target (GAE return)
    anchor_mean: jax.Array  # [B, A] mean of the anchor policy (zeros when no anchor)


def ppo_loss(
    params: dict,
    batch: PPOBatch,
    actor: nn.Module,
    critic: nn.Module,
    cfg: Any,
    old_log_std: jax.Array,
    anchor_log_std: jax.Array,
    actor_weight: jax.Array,
) -> tuple[jax.Array, dict]:
    """Total loss and diagnostics.

    params = {"actor": actor params, "critic": critic params}. cfg provides clip_eps,
    clip_value_loss, value_clip_eps, value_coef, entropy_coef, normalize_advantage, anchor,
    anchor_coef. actor_weight (0 or 1) switches the actor terms off during a value-only warm-up
    (their gradients are then exactly zero).
    """
    mean, log_std = actor.apply(params["actor"], batch.obs)
    log_prob = gaussian_log_prob(mean, log_std, batch.action)
    ratio = jnp.exp(log_prob - batch.old_log_prob)
    adv = batch.advantage
    if cfg.normalize_advantage:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * adv)
    policy_loss = -surrogate.mean()

    value = critic.apply(params["critic"], batch.privileged_obs)
    value_err = (value - batch.target) ** 2
    if cfg.clip_value_loss:
        clipped = batch.old_value + jnp.clip(value - batch.old_value, -cfg.value_clip_eps, cfg.value_clip_eps)
        value_err = jnp.maximum(value_err, (clipped - batch.target) ** 2)
    value_loss = 0.5 * value_err.mean()

    entropy = gaussian_entropy(log_std)  # state-independent std: one number
    kl = gaussian_kl(batch.old_mean, old_log_std, mean, log_std).mean()

    if cfg.anchor == "kl":
        anchor_loss = gaussian_kl(batch.anchor_mean, anchor_log_std, mean, log_std).mean()
    elif cfg.anchor == "bc":
        anchor_loss = jnp.mean(jnp.sum((mean - batch.anchor_mean) ** 2, axis=-1))
    else:
        anchor_loss = jnp.zeros(())

    actor_loss = policy_loss - cfg.entropy_coef * entropy + cfg.anchor_coef * anchor_loss
    total = actor_weight * actor_loss + cfg.value_coef * value_loss
    clip_frac = jnp.mean((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(jnp.float32))
    return total, dict(
        loss=total,
        policy_loss=policy_loss,
        value_loss=value_loss,
        entropy=entropy,
        kl=jax.lax.stop_gradient(kl),
        clip_frac=clip_frac,
        anchor_loss=anchor_loss,
        action_std=jnp.exp(log_std).mean(),
    )
