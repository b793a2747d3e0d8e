"""IQL's three networks: the PPO actor, the PPO critic as V, and a twin Q.

actor: `maroesl_jax.ppo.networks.make_actor(cfg.network, A)` on normalized policy obs;
  (mean [..., A], log_std [A]) of a diagonal Gaussian, no tanh. Identical module and params
  layout to PPO's, so the exported params are PPO's params.
V: `maroesl_jax.ppo.networks.make_critic(cfg.network)` on normalized privileged obs -> [...];
  the same module PPO's critic is, so it warm-starts it.
Q: `TwinQ` on (normalized privileged obs, action) -> (q1 [...], q2 [...]); two independent
  MLPs, params {"params": {"q1": {...}, "q2": {...}}}.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from maroesl_jax.iql.config import IQLConfig
from maroesl_jax.ppo.networks import ACTIVATIONS, Actor, Critic, make_actor, make_critic


class QMLP(nn.Module):
    hidden: Sequence[int]
    activation: str

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for i, width in enumerate(self.hidden):
            x = act(nn.Dense(width, name=f"hidden_{i}")(x))
        return nn.Dense(1, name="q")(x)[..., 0]


class TwinQ(nn.Module):
    hidden: Sequence[int]
    activation: str

    @nn.compact
    def __call__(self, privileged_obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = jnp.concatenate([privileged_obs, action], axis=-1)
        return (
            QMLP(self.hidden, self.activation, name="q1")(x),
            QMLP(self.hidden, self.activation, name="q2")(x),
        )


@dataclasses.dataclass(frozen=True)
class IQLNetworks:
    """The three modules of one IQL learner (hashable: static under jit)."""

    actor: Actor
    q: TwinQ
    v: Critic
    obs_size: int
    privileged_obs_size: int
    action_size: int

    def init(self, key: jax.Array) -> dict[str, Any]:
        """Fresh {"actor", "q", "v"} params of one learner."""
        k_a, k_q, k_v = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.obs_size))
        priv = jnp.zeros((1, self.privileged_obs_size))
        act = jnp.zeros((1, self.action_size))
        return dict(actor=self.actor.init(k_a, obs), q=self.q.init(k_q, priv, act), v=self.v.init(k_v, priv))


def make_networks(cfg: IQLConfig, obs_size: int, privileged_obs_size: int, action_size: int) -> IQLNetworks:
    for name, n in (
        ("obs_size", obs_size),
        ("privileged_obs_size", privileged_obs_size),
        ("action_size", action_size),
    ):
        if int(n) < 1:
            raise ValueError(f"make_networks: {name} must be >= 1, got {n}")
    return IQLNetworks(
        actor=make_actor(cfg.network, action_size),
        q=TwinQ(tuple(cfg.q_hidden), cfg.q_activation),
        v=make_critic(cfg.network),
        obs_size=int(obs_size),
        privileged_obs_size=int(privileged_obs_size),
        action_size=int(action_size),
    )
