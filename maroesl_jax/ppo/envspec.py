"""`EnvSpec`: the few env functions PPO needs, so the same trainer runs the Go2 env and test envs.

An env "module" (maroesl_jax.env.go2, or tests/ppo_toy_env.py) exposes single-env functions:
  reset(env, key, task=None) -> EnvState
  step(env, state, action[A]) -> EnvState   (auto-resets inside when done, keeping the task)
  default_task(env) -> Task
  obs_size(env), privileged_obs_size(env) -> int
  ACTION_SIZE: int
  task_from_gait(spec) -> Task   (optional; evaluation.rollouts.task_for uses it)
EnvState must carry obs, privileged_obs, reward_state, done, terminated, truncated,
final_obs, final_privileged_obs and episode_step. PPO vmaps over envs and candidates itself.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, Callable

_REQUIRED = ("reset", "step", "default_task", "obs_size", "privileged_obs_size", "ACTION_SIZE")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Single-env functions of an env module. Hashable, so it can be a static jit argument."""

    reset: Callable[..., Any]
    step: Callable[..., Any]
    default_task: Callable[[Any], Any]
    obs_size: Callable[[Any], int]
    privileged_obs_size: Callable[[Any], int]
    action_size: int
    name: str = "env"
    task_from_gait: Callable[[Any], Any] | None = None  # GaitSpec -> Task, when the module has one


def env_spec(module: types.ModuleType | EnvSpec | None = None) -> EnvSpec:
    """EnvSpec of an env module (default: the Go2 MJX env, maroesl_jax.env.go2)."""
    if isinstance(module, EnvSpec):
        return module
    if module is None:
        try:
            from maroesl_jax.env import go2 as module  # noqa: PLW0127 (lazy: MJX import is slow)
        except ImportError as e:  # pragma: no cover - only before the env exists
            raise ImportError(
                "the Go2 env (maroesl_jax.env.go2) is not importable; pass env_spec(your_env_module) "
                f"explicitly (e.g. tests/ppo_toy_env.py): {e}"
            ) from e
    missing = [name for name in _REQUIRED if not hasattr(module, name)]
    if missing:
        raise TypeError(
            f"env module {getattr(module, '__name__', module)!r} lacks {', '.join(missing)}; "
            f"an env module must define {', '.join(_REQUIRED)}"
        )
    return EnvSpec(
        reset=module.reset,
        step=module.step,
        default_task=module.default_task,
        obs_size=module.obs_size,
        privileged_obs_size=module.privileged_obs_size,
        action_size=int(module.ACTION_SIZE),
        name=getattr(module, "__name__", "env"),
        task_from_gait=getattr(module, "task_from_gait", None),
    )
