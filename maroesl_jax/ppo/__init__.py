"""PPO in JAX for a population of reward candidates (MA-ROESL phases 1 and 3, SDS baseline).

Entry points: `make_train` (jitted init/train_chunk), `run` (checkpointed Python loop),
`rollout`, the `Policy` struct and its files (`save_policy`/`load_policy`), and the
offline `Dataset` (`save_dataset`/`load_dataset`/`concat_datasets`).
"""

from maroesl_jax.ppo.checkpoint import Checkpointer, load_policy, save_policy
from maroesl_jax.ppo.config import DatasetConfig, PPOConfig
from maroesl_jax.ppo.dataset import Dataset, concat_datasets, load_dataset, save_dataset
from maroesl_jax.ppo.envspec import EnvSpec, env_spec
from maroesl_jax.ppo.networks import (
    NetworkConfig,
    Policy,
    make_actor,
    make_critic,
    make_policy,
    policy_action,
    policy_distribution,
)
from maroesl_jax.ppo.normalizer import NormalizerState, init_normalizer, normalize, update_normalizer
from maroesl_jax.ppo.rollout import (
    Trajectory,
    lower_rollout,
    lower_rollout_many,
    qpos_from_trajectory,
    rollout,
    rollout_many,
)
from maroesl_jax.ppo.runner import RunResult, load_run_dataset, run
from maroesl_jax.ppo.train import (
    Trainer,
    TrainState,
    WarmStart,
    make_train,
    reward_signature,
    stack_reward_fns,
)

__all__ = [
    "Checkpointer",
    "load_policy",
    "save_policy",
    "DatasetConfig",
    "PPOConfig",
    "Dataset",
    "concat_datasets",
    "load_dataset",
    "save_dataset",
    "EnvSpec",
    "env_spec",
    "NetworkConfig",
    "Policy",
    "make_actor",
    "make_critic",
    "make_policy",
    "policy_action",
    "policy_distribution",
    "NormalizerState",
    "init_normalizer",
    "normalize",
    "update_normalizer",
    "Trajectory",
    "qpos_from_trajectory",
    "rollout",
    "lower_rollout",
    "rollout_many",
    "lower_rollout_many",
    "RunResult",
    "load_run_dataset",
    "run",
    "Trainer",
    "TrainState",
    "WarmStart",
    "make_train",
    "stack_reward_fns",
    "reward_signature",
]
