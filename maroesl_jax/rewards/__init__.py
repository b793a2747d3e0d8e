"""Rewards as code: the reward format and its sandboxed compiler, K-candidate evaluation and
relabeling, the built-in gait templates, gait metrics from contacts, and rewards scored on
kinematic reference gaits (reference_rewards.py).

Submodules load lazily, so `from maroesl_jax.rewards.gait_metrics import gait_metrics` does not
import JAX. Main entry points:

- compile_reward(source) -> RewardFn; RewardCompileError (compiler.py, checker.py)
- stack_rewards(fns) -> StackedReward; relabel(states, fns) -> Relabeled (relabel.py)
- reward_source(spec, weights), RewardWeights, DEFAULT_WEIGHTS, default_weights(spec) (templates.py)
- gait_metrics(contacts, dt), gait_match(metrics, spec), gait_match_score (gait_metrics.py)
- plot_contact_pattern(contacts, dt, path) (plots.py)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "compile_reward": "compiler",
    "RewardFn": "compiler",
    "reward_prompt_doc": "compiler",
    "reward_format_doc": "compiler",
    "extract_code": "compiler",
    "standing_reward_state": "dynamic_checks",
    "RewardCompileError": "checker",
    "Problem": "checker",
    "check_code": "checker",
    "stack_rewards": "relabel",
    "StackedReward": "relabel",
    "relabel": "relabel",
    "Relabeled": "relabel",
    "reward_source": "templates",
    "RewardWeights": "templates",
    "DEFAULT_WEIGHTS": "templates",
    "default_weights": "templates",
    "gait_metrics": "gait_metrics",
    "gait_match": "gait_metrics",
    "gait_match_score": "gait_metrics",
    "GaitMetrics": "gait_metrics",
    "GaitMatch": "gait_metrics",
    "contacts_from_spec": "gait_metrics",
    "plot_contact_pattern": "plots",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'maroesl_jax.rewards' has no attribute {name!r}")
    return getattr(importlib.import_module(f"maroesl_jax.rewards.{module}"), name)
