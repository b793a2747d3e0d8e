"""IQL offline RL for K relabeled reward candidates at once (MA-ROESL phase 2).

    rewards = relabel_rewards(dataset, reward_fns)                 # [K, N]
    data, stats = make_device_data(dataset, rewards, cfg)          # shared dataset on device
    learner = make_learner(cfg, obs_size, privileged_obs_size, action_size)
    result = train(learner, data, key)                             # one vmapped, scanned program
    policies = [learner.policy(result.states, stats, k) for k in range(K)]
    export_candidate(path, learner, result.states, stats, k=best)  # phase-3 warm start

The judge's rollouts of the K policies are `maroesl_jax.evaluation.judge_rollouts.evaluate_policies`;
all of it at once, with the timings and phase2.json that `learn` records, is
`maroesl_jax.pipeline.phase2.run_phase2(dataset, reward_fns, env, key, gait_spec, judge=OfflineJudge())`.
"""

from maroesl_jax.iql.config import ACTOR_INITS, IQLConfig
from maroesl_jax.iql.data import (
    DataStats,
    DeviceData,
    dataset_normalizers,
    make_device_data,
    prepare_rewards,
    relabel_rewards,
    reward_scale,
)
from maroesl_jax.iql.diagnostics import action_spread, reward_judge_agreement, spread_note
from maroesl_jax.iql.export import (
    actor_for_obs_norm,
    export_candidate,
    load_warm_start,
    policy_std,
    save_warm_start,
    value_in_reward_units,
    warm_start_from_iql,
    with_max_std,
    with_min_std,
)
from maroesl_jax.iql.learner import (
    Batch,
    IQLLearner,
    IQLResult,
    IQLState,
    make_learner,
    select_states,
    stack_states,
    train,
    unstack_state,
)
from maroesl_jax.iql.networks import IQLNetworks, TwinQ, make_networks

__all__ = [
    "ACTOR_INITS",
    "IQLConfig",
    "DataStats",
    "DeviceData",
    "dataset_normalizers",
    "make_device_data",
    "prepare_rewards",
    "relabel_rewards",
    "reward_scale",
    "action_spread",
    "spread_note",
    "reward_judge_agreement",
    "actor_for_obs_norm",
    "export_candidate",
    "load_warm_start",
    "save_warm_start",
    "value_in_reward_units",
    "warm_start_from_iql",
    "with_min_std",
    "with_max_std",
    "policy_std",
    "Batch",
    "IQLLearner",
    "IQLResult",
    "IQLState",
    "make_learner",
    "select_states",
    "stack_states",
    "train",
    "unstack_state",
    "IQLNetworks",
    "TwinQ",
    "make_networks",
]
