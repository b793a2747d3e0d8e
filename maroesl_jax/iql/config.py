"""IQL configuration: one frozen dataclass, one docstring per field, validated once.

Defaults are the paper's locomotion settings (Kostrikov et al. 2022, official configs):
expectile 0.7, inverse temperature 3.0 with AWR weights clipped at 100, Polyak tau 0.005,
gamma 0.99, Adam 3e-4 for actor, twin Q and V, the actor's learning rate on a cosine decay
to 0 over the run, batch 256. Two deliberate differences, both for MA-ROESL:

- Networks. The actor is the PPO actor (`maroesl_jax.ppo.networks.make_actor`, layout set by
  `network`), so phase 3 starts from it without conversion; V is the PPO critic module on the
  privileged obs, so it warm-starts PPO's critic. The twin Q keeps the paper's 2 x 256 MLPs.
- Steps. The paper trains 1M gradient steps. Phase 2 must cost less for K = 8 candidates than
  one PPO candidate, so the default is 250k steps; `benchmarks/iql_throughput.py` reports the
  time of both settings.
"""

from __future__ import annotations

import dataclasses

from maroesl_jax.ppo.networks import ACTIVATIONS, NetworkConfig

REWARD_NORMS = ("step_spread", "std", "none")
ACTOR_INITS = ("scratch", "phase1")


@dataclasses.dataclass(frozen=True)
class IQLConfig:
    """Implicit Q-learning for K relabeled reward candidates trained side by side (vmapped)."""

    # --- IQL ---
    expectile: float = 0.7
    """Expectile of the value regression (0.5 = mean; towards 1 = max over dataset actions)."""
    beta: float = 3.0
    """Inverse temperature of the advantage-weighted actor loss: weight = exp(beta * advantage)."""
    max_weight: float = 100.0
    """AWR weights are clipped at this value."""
    gamma: float = 0.99
    """Discount per control step (the same as PPO's, so the exported V fits PPO's critic)."""
    tau: float = 0.005
    """Polyak rate of the target Q: target <- tau * online + (1 - tau) * target, every step."""
    # --- optimisation ---
    actor_lr: float = 3e-4
    """Adam learning rate of the actor (start value of the cosine decay)."""
    q_lr: float = 3e-4
    """Adam learning rate of the twin Q."""
    value_lr: float = 3e-4
    """Adam learning rate of V."""
    actor_cosine_decay: bool = True
    """Decay the actor's learning rate to 0 along a cosine over num_steps (paper); False: constant."""
    num_steps: int = 250_000
    """Gradient steps per candidate (paper: 1M; see the module docstring)."""
    batch_size: int = 256
    """Transitions per gradient step and candidate."""
    shared_indices: bool = True
    """All candidates train on the same minibatch indices each step (one gather for all K, and
    candidates differ only by their rewards, which is what a ranking should measure).
    False: each candidate draws its own indices from its own key."""
    chunk_steps: int = 5_000
    """Gradient steps per jitted call (progress bar, metrics and NaN checks once per call)."""
    scan_unroll: int = 8
    """Gradient steps per iteration of the compiled loop (lax.scan's unroll). A step at batch 256 is
    latency-bound on a GPU; unrolling trades compile time for less loop overhead (H100, K = 8:
    0.424 ms per step at 1, 0.390 ms at 8, about 12 s more compile, which the persistent
    compilation cache pays once). The math is the same for any value."""
    # --- networks ---
    network: NetworkConfig = NetworkConfig()
    """Actor and V layout: must equal the phase-3 PPOConfig.network (actor_hidden, critic_hidden,
    activation, init_std, obs_clip)."""
    q_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of each of the two Q MLPs (input: privileged obs and action)."""
    q_activation: str = "relu"
    """Hidden activation of the Q MLPs."""
    log_std_min: float = -5.0
    """The actor's log-std parameter is kept in [log_std_min, log_std_max] after every update."""
    log_std_max: float = 2.0
    """Upper bound of the actor's log-std."""
    # --- data ---
    termination_penalty: float = 2.0
    """Subtracted from the relabeled reward on a terminal (fall) step before normalisation; set it
    to the phase-3 PPOConfig.termination_penalty so IQL optimises what PPO will."""
    reward_norm: str = "step_spread"
    """Per-candidate reward scaling (never an offset, which would change the value of surviving):
    step_spread: reward_norm_target / (p95 - p5) of the candidate's per-step rewards on non-terminal
    steps, the per-step analogue of D4RL's 1000 / (max - min episode return) for 1000-step
    episodes; std: reward_norm_target / std; none: unscaled."""
    reward_norm_target: float = 1.0
    """Spread (or std) the normalised per-step rewards get."""
    actor_init: str = "scratch"
    """Where the K actors start: scratch (fresh weights, as in the paper) or phase1 (each starts as
    the best phase-1 PPO policy, with its normalizer folded into the first layer, and AWR moves it
    by its own reward's advantage; the caller passes that policy: learn does). The critics always
    start fresh."""
    action_clip: float | None = None
    """Clip dataset actions to [-c, c] (e.g. the env's action_clip, 4.0 for Go2) before training."""
    donate_state: bool = True
    """Donate the learner state's buffers to each jitted chunk (the input state becomes unusable)."""
    devices: int | None = None
    """Spread the K learners over the first `devices` of jax.devices() (all hosts' devices under
    jax.distributed), K / devices per device, the dataset copied to each; K must be a multiple.
    None: one device, no sharding."""

    def __post_init__(self):
        self.validate()

    @classmethod
    def tiny(cls, **overrides) -> "IQLConfig":
        """Small networks and few steps for CPU tests and smoke runs."""
        base = dict(
            num_steps=200,
            chunk_steps=100,
            batch_size=32,
            q_hidden=(32, 32),
            donate_state=False,
            scan_unroll=1,
            network=NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)),
        )
        base.update(overrides)
        return cls(**base)

    @property
    def num_chunks(self) -> int:
        return self.num_steps // self.chunk_steps

    def validate(self) -> None:
        for name in ("num_steps", "batch_size", "chunk_steps", "scan_unroll"):
            if getattr(self, name) < 1:
                raise ValueError(f"IQLConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.num_steps % self.chunk_steps:
            lo = max(self.chunk_steps, self.num_steps // self.chunk_steps * self.chunk_steps)
            raise ValueError(
                f"IQLConfig.num_steps={self.num_steps} is not a multiple of chunk_steps="
                f"{self.chunk_steps}; use num_steps={lo} or a chunk_steps that divides it"
            )
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"IQLConfig.expectile must be in (0, 1), got {self.expectile}")
        if not self.beta >= 0.0 or not self.max_weight > 0.0:
            raise ValueError(
                f"IQLConfig needs beta >= 0 and max_weight > 0, got {self.beta}, {self.max_weight}"
            )
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"IQLConfig.gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"IQLConfig.tau must be in (0, 1], got {self.tau}")
        for name in ("actor_lr", "q_lr", "value_lr"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"IQLConfig.{name} must be > 0, got {getattr(self, name)}")
        if not self.q_hidden or min(self.q_hidden) < 1:
            raise ValueError(
                f"IQLConfig.q_hidden must be a non-empty tuple of positive ints, got {self.q_hidden}"
            )
        if self.q_activation not in ACTIVATIONS:
            raise ValueError(
                f"IQLConfig.q_activation={self.q_activation!r}; choose one of {', '.join(ACTIVATIONS)}"
            )
        if not self.log_std_min < self.log_std_max:
            raise ValueError(
                f"IQLConfig needs log_std_min < log_std_max, got {self.log_std_min}, {self.log_std_max}"
            )
        if self.reward_norm not in REWARD_NORMS:
            raise ValueError(
                f"IQLConfig.reward_norm={self.reward_norm!r}; choose one of {', '.join(REWARD_NORMS)}"
            )
        if not self.reward_norm_target > 0.0:
            raise ValueError(f"IQLConfig.reward_norm_target must be > 0, got {self.reward_norm_target}")
        if self.termination_penalty < 0.0:
            raise ValueError(f"IQLConfig.termination_penalty must be >= 0, got {self.termination_penalty}")
        if self.actor_init not in ACTOR_INITS:
            raise ValueError(
                f"IQLConfig.actor_init={self.actor_init!r}; choose one of {', '.join(ACTOR_INITS)}"
            )
        if self.action_clip is not None and not self.action_clip > 0.0:
            raise ValueError(f"IQLConfig.action_clip must be > 0 or None, got {self.action_clip}")
        if self.devices is not None and (
            isinstance(self.devices, bool) or not isinstance(self.devices, int) or self.devices < 1
        ):
            raise ValueError(f"IQLConfig.devices must be None or a device count >= 1, got {self.devices!r}")

    def check_ppo_compatible(self, ppo_cfg) -> None:
        """Raise if a PPOConfig could not warm-start from this IQL setup without conversion."""
        problems = []
        if ppo_cfg.network != self.network:
            problems.append(f"network: IQL {self.network} vs PPO {ppo_cfg.network}")
        if abs(ppo_cfg.gamma - self.gamma) > 1e-12:
            problems.append(f"gamma: IQL {self.gamma} vs PPO {ppo_cfg.gamma} (the exported V would be off)")
        if abs(ppo_cfg.termination_penalty - self.termination_penalty) > 1e-12:
            problems.append(
                f"termination_penalty: IQL {self.termination_penalty} vs PPO {ppo_cfg.termination_penalty}"
            )
        if problems:
            raise ValueError(
                "IQL and PPO settings disagree: "
                + "; ".join(problems)
                + ". Build IQLConfig(network=ppo_cfg.network, gamma=ppo_cfg.gamma, "
                "termination_penalty=ppo_cfg.termination_penalty)."
            )
