"""PPO configuration: frozen dataclasses, one docstring per field, validated once."""

from __future__ import annotations

import dataclasses
import math

from maroesl_jax.ppo.losses import ANCHORS
from maroesl_jax.ppo.networks import NetworkConfig

LR_SCHEDULES = ("adaptive", "constant", "linear")


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """Which transitions to keep for the offline dataset while training."""

    collect: bool = False
    """Keep transitions at all."""
    every: int = 1
    """Keep the rollout of every `every`-th iteration (the last one of each group); chunk_iters must be a multiple."""
    env_fraction: float = 1.0
    """Fraction of each candidate's envs that is kept (the first ceil(fraction * num_envs) env slots)."""
    max_transitions: int | None = None
    """Budget per candidate; once reached, that candidate's later transitions are dropped. None: no limit."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO for a population of K reward candidates. Defaults are for one GPU (MA-ROESL / rsl_rl-like)."""

    # --- batch ---
    num_envs: int = 4096
    """Parallel envs per candidate."""
    unroll_length: int = 24
    """Env steps per env per iteration (the batch is num_envs * unroll_length per candidate)."""
    num_epochs: int = 5
    """Passes over the batch per iteration."""
    num_minibatches: int = 4
    """Minibatches per epoch; must divide num_envs * unroll_length."""
    # --- returns ---
    gamma: float = 0.99
    """Discount per control step."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    termination_penalty: float = 2.0
    """Subtracted from the reward on a terminal step (a fall); not added on a time-limit truncation."""
    # --- loss ---
    clip_eps: float = 0.2
    """PPO ratio clip."""
    clip_value_loss: bool = True
    """Clip the value change to +- value_clip_eps around the rollout value (pessimistic max of both errors)."""
    value_clip_eps: float = 0.2
    """Value clip range."""
    value_coef: float = 1.0
    """Weight of the value loss (0.5 * squared error)."""
    entropy_coef: float = 0.01
    """Entropy bonus weight."""
    normalize_advantage: bool = True
    """Standardize advantages per minibatch."""
    # --- optimizer ---
    learning_rate: float = 1e-3
    """Initial Adam learning rate."""
    lr_schedule: str = "adaptive"
    """adaptive (rsl_rl: /1.5 when KL > 2 desired_kl, *1.5 when KL < desired_kl / 2), constant, or linear decay."""
    desired_kl: float = 0.01
    """Target KL for the adaptive schedule."""
    lr_min: float = 1e-5
    """Lower bound of the learning rate."""
    lr_max: float = 1e-2
    """Upper bound of the learning rate."""
    max_grad_norm: float = 1.0
    """Global gradient-norm clip."""
    # --- observations and actions ---
    normalize_obs: bool = True
    """Running mean/std normalization of actor and critic inputs."""
    normalizer_max_count: float | None = None
    """Stop updating the normalizers once they have seen this many samples (0: keep the initial/warm-start ones)."""
    action_clip: float | None = None
    """Clip sampled actions to [-c, c] before the env (None: the env clips targets and torques itself)."""
    # --- fine-tuning from a given policy ---
    value_warmup_iters: int = 0
    """First iterations train only the critic (the actor and its std stay fixed)."""
    anchor: str = "none"
    """Regularize towards the initial policy: none, kl (KL(initial || current)) or bc (squared mean difference)."""
    anchor_coef: float = 0.0
    """Weight of the anchor term."""
    # --- run ---
    num_iterations: int = 1000
    """Iterations of the whole run; a multiple of chunk_iters."""
    chunk_iters: int = 10
    """Iterations per jitted train_chunk call (metrics, logs and NaN checks come back once per chunk)."""
    checkpoint_every: int = 100
    """Checkpoint at the end of the first chunk past every multiple of this many iterations, and at the end."""
    keep_checkpoints: int = 3
    """Checkpoints kept on disk (the newest ones)."""
    donate_state: bool = True
    """Donate the train state's buffers to train_chunk (halves GPU memory; the old state becomes unusable)."""
    devices: int | None = None
    """Spread the K candidates over the first `devices` of jax.devices() (all hosts' devices under
    jax.distributed), K / devices per device; K must be a multiple. None: one device, no sharding."""
    network: NetworkConfig = NetworkConfig()
    """Actor and critic sizes."""
    dataset: DatasetConfig = DatasetConfig()
    """Offline dataset collection."""

    def __post_init__(self):
        self.validate()

    @classmethod
    def tiny(cls, **overrides) -> "PPOConfig":
        """Small batches and networks for CPU tests and smoke runs."""
        base = dict(
            num_envs=8,
            unroll_length=8,
            num_epochs=2,
            num_minibatches=2,
            num_iterations=2,
            chunk_iters=2,
            checkpoint_every=2,
            donate_state=False,
            network=NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)),
        )
        base.update(overrides)
        return cls(**base)

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def collect_envs(self) -> int:
        return max(1, math.ceil(self.dataset.env_fraction * self.num_envs))

    @property
    def max_dataset_rows(self) -> int:
        """The most transitions one candidate's run keeps (its whole budget; 0 without collection)."""
        if not self.dataset.collect:
            return 0
        rows = self.num_iterations // self.dataset.every * self.unroll_length * self.collect_envs
        return rows if self.dataset.max_transitions is None else min(rows, self.dataset.max_transitions)

    def validate(self) -> None:
        def positive(name):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")

        for name in (
            "num_envs",
            "unroll_length",
            "num_epochs",
            "num_minibatches",
            "num_iterations",
            "chunk_iters",
            "checkpoint_every",
            "keep_checkpoints",
        ):
            positive(name)
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"num_envs * unroll_length = {self.batch_size} is not divisible by "
                f"num_minibatches = {self.num_minibatches}; pick a divisor"
            )
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"PPOConfig.lr_schedule={self.lr_schedule!r}; choose one of {', '.join(LR_SCHEDULES)}"
            )
        if self.anchor not in ANCHORS:
            raise ValueError(f"PPOConfig.anchor={self.anchor!r}; choose one of {', '.join(ANCHORS)}")
        if self.num_iterations % self.chunk_iters:
            rounded = math.ceil(self.num_iterations / self.chunk_iters) * self.chunk_iters
            raise ValueError(
                f"num_iterations={self.num_iterations} is not a multiple of chunk_iters="
                f"{self.chunk_iters}; round it to {rounded}"
            )
        d = self.dataset
        if d.collect:
            if d.every < 1 or self.chunk_iters % d.every:
                raise ValueError(
                    f"dataset.every={d.every} must be >= 1 and divide chunk_iters={self.chunk_iters}"
                )
            if not 0.0 < d.env_fraction <= 1.0:
                raise ValueError(f"dataset.env_fraction must be in (0, 1], got {d.env_fraction}")
            if d.max_transitions is not None and d.max_transitions < 1:
                raise ValueError(f"dataset.max_transitions must be >= 1 or None, got {d.max_transitions}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("PPOConfig.gamma and gae_lambda must be in [0, 1]")
        if not 0.0 < self.lr_min <= self.learning_rate <= self.lr_max:
            raise ValueError(
                f"need 0 < lr_min <= learning_rate <= lr_max, got {self.lr_min}, "
                f"{self.learning_rate}, {self.lr_max}"
            )
        if self.value_warmup_iters < 0:
            raise ValueError("PPOConfig.value_warmup_iters must be >= 0")
        if self.devices is not None and (
            isinstance(self.devices, bool) or not isinstance(self.devices, int) or self.devices < 1
        ):
            raise ValueError(f"PPOConfig.devices must be None or a device count >= 1, got {self.devices!r}")
