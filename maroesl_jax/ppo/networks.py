"""Actor and critic MLPs, the Gaussian action distribution, and the `Policy` struct.

The actor's layout is a contract: the IQL learner builds the same module for warm start.

Actor (`make_actor(net, action_size)`): input = normalized obs [..., obs_size]
  params = {"params": {"hidden_0": Dense(h0), ..., "hidden_{n-1}": Dense(h_{n-1}),
                       "mean": Dense(action_size), "log_std": [action_size]}}
  hidden layers use `net.activation`; output (mean [..., A], log_std [A]) of a diagonal
  Gaussian with a state-independent log-std. No tanh: the env clips targets and torques.
  The deterministic action is the mean.
Critic (`make_critic(net)`): input = normalized privileged obs
  params = {"params": {"hidden_0": ..., "value": Dense(1)}} -> value [...].
Observations are normalized outside the networks, with `normalizer.normalize(state, x,
clip=net.obs_clip)`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from maroesl_jax.ppo.normalizer import NormalizerState, init_normalizer, normalize

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "elu": nn.elu,
    "swish": nn.swish,
    "silu": nn.swish,
    "tanh": nn.tanh,
    "relu": nn.relu,
}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the actor and critic."""

    actor_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the actor MLP."""
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the critic MLP (input: privileged obs)."""
    activation: str = "elu"
    """Hidden activation: elu, swish (= silu), tanh or relu."""
    init_std: float = 1.0
    """Initial action standard deviation (exp of the log-std parameter)."""
    obs_clip: float = 10.0
    """Normalized observations are clipped to [-obs_clip, obs_clip]."""

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"NetworkConfig.activation={self.activation!r}; choose one of {', '.join(ACTIVATIONS)}"
            )
        if not self.actor_hidden or not self.critic_hidden or min(self.actor_hidden + self.critic_hidden) < 1:
            raise ValueError("NetworkConfig hidden sizes must be non-empty tuples of positive ints")
        if not self.init_std > 0:
            raise ValueError(f"NetworkConfig.init_std must be > 0, got {self.init_std}")


class Actor(nn.Module):
    hidden: Sequence[int]
    activation: str
    action_size: int
    init_log_std: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        act = ACTIVATIONS[self.activation]
        x = obs
        for i, width in enumerate(self.hidden):
            x = act(nn.Dense(width, name=f"hidden_{i}")(x))
        # A small last layer starts the policy near the default pose (mean ~ 0).
        mean = nn.Dense(
            self.action_size,
            name="mean",
            kernel_init=nn.initializers.variance_scaling(0.01, "fan_in", "uniform"),
        )(x)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        return mean, log_std


class Critic(nn.Module):
    hidden: Sequence[int]
    activation: str

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        x = obs
        for i, width in enumerate(self.hidden):
            x = act(nn.Dense(width, name=f"hidden_{i}")(x))
        return nn.Dense(1, name="value")(x)[..., 0]


def make_actor(net: NetworkConfig, action_size: int) -> Actor:
    return Actor(
        hidden=tuple(net.actor_hidden),
        activation=net.activation,
        action_size=action_size,
        init_log_std=math.log(net.init_std),
    )


def make_critic(net: NetworkConfig) -> Critic:
    return Critic(hidden=tuple(net.critic_hidden), activation=net.activation)


def init_actor_params(net: NetworkConfig, key: jax.Array, obs_size: int, action_size: int) -> Any:
    return make_actor(net, action_size).init(key, jnp.zeros((1, obs_size)))


def init_critic_params(net: NetworkConfig, key: jax.Array, privileged_obs_size: int) -> Any:
    return make_critic(net).init(key, jnp.zeros((1, privileged_obs_size)))


# --- diagonal Gaussian -------------------------------------------------------------------------

_LOG_2PI = math.log(2.0 * math.pi)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """log N(x; mean, exp(log_std)^2), summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * _LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    return jnp.sum(log_std + 0.5 * (_LOG_2PI + 1.0), axis=-1)


def gaussian_kl(
    mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array, log_std_q: jax.Array
) -> jax.Array:
    """KL(p || q) of diagonal Gaussians, summed over the last axis."""
    var_p = jnp.exp(2.0 * log_std_p)
    var_q = jnp.exp(2.0 * log_std_q)
    return jnp.sum(log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2.0 * var_q) - 0.5, axis=-1)


# --- Policy ------------------------------------------------------------------------------------


@struct.dataclass
class Policy:
    """Everything needed to act: actor params + the obs normalizer they were trained with.

    actor_params: params of `make_actor(net, action_size)` (layout in the module docstring).
    obs_norm: NormalizerState over obs [obs_size].
    """

    actor_params: Any
    obs_norm: NormalizerState
    net: NetworkConfig = struct.field(pytree_node=False, default=NetworkConfig())
    action_size: int = struct.field(pytree_node=False, default=12)


def make_policy(net: NetworkConfig, key: jax.Array, obs_size: int, action_size: int) -> Policy:
    """A freshly initialised policy with an empty normalizer."""
    return Policy(
        actor_params=init_actor_params(net, key, obs_size, action_size),
        obs_norm=init_normalizer(obs_size),
        net=net,
        action_size=action_size,
    )


def policy_distribution(policy: Policy, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(mean [..., A], log_std [A]) of the action distribution at raw (unnormalized) obs [..., obs]."""
    x = normalize(policy.obs_norm, obs, clip=policy.net.obs_clip)
    return make_actor(policy.net, policy.action_size).apply(policy.actor_params, x)


def policy_action(
    policy: Policy, obs: jax.Array, key: jax.Array | None = None, deterministic: bool = True
) -> jax.Array:
    """Action [..., A] at raw obs [..., obs]: the mean, or a Gaussian sample when deterministic=False."""
    mean, log_std = policy_distribution(policy, obs)
    if deterministic:
        return mean
    if key is None:
        raise ValueError("policy_action(deterministic=False) needs a PRNG key")
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)


def policy_log_prob(policy: Policy, obs: jax.Array, action: jax.Array) -> jax.Array:
    mean, log_std = policy_distribution(policy, obs)
    return gaussian_log_prob(mean, log_std, action)


def num_params(params: Any) -> int:
    return int(sum(x.size for x in jax.tree.leaves(params)))


def _check_normalizer(norm: NormalizerState, size: int, what: str) -> None:
    if norm.mean.shape[-1] != size:
        raise ValueError(f"{what} normalizer has size {norm.mean.shape[-1]}, expected {size}")
