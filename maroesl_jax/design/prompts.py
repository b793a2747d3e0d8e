"""Prompt files (maroesl_jax/prompts/*.md) and how they are filled in.

PROMPT_VERSION = 3. Bump it, and the "version N" in the header line of every prompt file,
whenever a prompt's wording changes: the version is saved with every VLM request, so a run
directory always says which prompts produced its rewards. (A wording change also changes
the replay keys, so old recordings are never served for new prompts.)

Each file is Markdown with sections marked `<!-- section: name -->`; `$name` placeholders
are filled with `string.Template`, so a missing value is an error, not a silent gap.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import re
import string
from functools import lru_cache
from typing import Any, Mapping, Sequence

import numpy as np

from maroesl_jax.gait import FEET, GaitSpec, circular_distance

PROMPT_VERSION = 3
PROMPT_FILES = ("designer", "judge", "env_go2")

_HEADER_RE = re.compile(r"<!--\s*maroesl prompt:\s*(\w+),\s*version\s+(\d+)\s*-->")
_SECTION_RE = re.compile(r"<!--\s*section:\s*(\w+)\s*-->")


class PromptError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class PromptFile:
    name: str
    version: int
    sections: Mapping[str, str]

    def render(self, section: str, **values: Any) -> str:
        if section not in self.sections:
            raise PromptError(
                f"prompt {self.name!r} has no section {section!r}; it has {sorted(self.sections)}"
            )
        try:
            return (
                string.Template(self.sections[section])
                .substitute({k: str(v) for k, v in values.items()})
                .strip()
            )
        except KeyError as e:
            raise PromptError(f"prompt {self.name}.{section} needs a value for ${e.args[0]}") from None


def parse_prompt(name: str, text: str) -> PromptFile:
    header = _HEADER_RE.search(text)
    if not header or header.group(1) != name:
        raise PromptError(
            f"prompt file {name}.md must start with '<!-- maroesl prompt: {name}, version N -->'"
        )
    parts = _SECTION_RE.split(text)
    # parts = [preamble, name1, body1, name2, body2, ...]
    sections = {parts[i]: parts[i + 1].strip("\n") for i in range(1, len(parts) - 1, 2)}
    if not sections:
        raise PromptError(f"prompt file {name}.md has no '<!-- section: ... -->' markers")
    return PromptFile(name=name, version=int(header.group(2)), sections=sections)


@lru_cache(maxsize=None)
def load_prompt(name: str) -> PromptFile:
    """A packaged prompt file by name (without .md)."""
    if name not in PROMPT_FILES:
        raise PromptError(f"unknown prompt {name!r}; prompt files: {PROMPT_FILES}")
    text = (
        importlib.resources.files("maroesl_jax").joinpath("prompts", f"{name}.md").read_text(encoding="utf-8")
    )
    return parse_prompt(name, text)


# --------------------------------------------------------------------------- pieces
def default_env_description(
    control_dt_s: float = 0.02, episode_s: float = 20.0, stand_height_m: float = 0.25
) -> str:
    """The Go2 environment as the reward writer is told about it; pass the env config's values."""
    return load_prompt("env_go2").render(
        "description",
        control_dt_s=f"{control_dt_s:g}",
        control_hz=f"{1.0 / control_dt_s:g}",
        episode_s=f"{episode_s:g}",
        stand_height_m=f"{stand_height_m:g}",
    )


def env_description_from_params(params: Any, stand_height_m: float = 0.25) -> str:
    """From a `maroesl_jax.env.params.EnvParams` (duck-typed: ctrl_dt, episode_length)."""
    dt = float(params.ctrl_dt)
    return default_env_description(dt, float(params.episode_length) * dt, stand_height_m)


def describe_gait(spec: GaitSpec | None, confidence: float | None = None) -> str:
    """One paragraph on a GaitSpec, in words and numbers."""
    if spec is None:
        return "No gait estimate is available; read the gait from the frames."
    offsets = ", ".join(f"{f} {o:.2f}" for f, o in zip(FEET, spec.offsets))
    pairs = _pairs(spec.offsets)
    conf = "" if confidence is None else f" (confidence {confidence:.2f})"
    return (
        f"gait: {spec.name}{conf}; {pairs}; stride frequency {spec.stride_hz:.2f} Hz; duty factor "
        f"{spec.duty:.2f} (fraction of each stride a foot is on the ground); per-foot phase offsets in cycles: "
        f"{offsets}; forward speed about {spec.forward_speed:.2f} m/s; base height {spec.base_height:.2f} m; "
        f"swing-foot clearance {spec.foot_clearance:.2f} m."
    )


def _pairs(offsets: Sequence[float]) -> str:
    groups: list[tuple[float, list[str]]] = []
    for foot, o in zip(FEET, offsets):
        for phase, members in groups:
            if circular_distance(o, phase) < 0.05:
                members.append(foot)
                break
        else:
            groups.append((o, [foot]))
    return "feet moving together: " + "; ".join("+".join(m) for _, m in groups)


def format_traces(traces: Mapping[str, Sequence[float]], samples: int = 10) -> str:
    """Eureka-style reward-term lines: ten samples along training, then max, mean and min."""
    lines = []
    for name, values in traces.items():
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.size == 0:
            continue
        idx = np.unique(np.linspace(0, v.size - 1, min(samples, v.size)).round().astype(int))
        picked = ", ".join(f"{x:.3g}" for x in v[idx])
        lines.append(f"{name}: [{picked}], Max: {v.max():.3g}, Mean: {v.mean():.3g}, Min: {v.min():.3g}")
    return "\n".join(lines)


def format_metrics(metrics: Mapping[str, float]) -> str:
    return "\n".join(
        f"- {k}: {v:.4g}" if isinstance(v, (int, float)) else f"- {k}: {v}" for k, v in metrics.items()
    )


# --------------------------------------------------------------------------- reward format
# A small reward in the compiler's format, used as the example only when the reward templates
# cannot be imported; test_vlm_designer checks that it compiles.
FALLBACK_REWARD_EXAMPLE = """\
def compute_reward(s):
    offsets = (0.0, 0.5, 0.5, 0.0)  # trot: FL+RR, then FR+RL
    duty = 0.5
    desired = phase_contact_target(s.gait_phase, offsets, duty)
    contact = s.foot_contact.astype(jnp.float32)
    gait = jnp.mean(1.0 - jnp.abs(desired - contact), axis=-1)
    vel_err = jnp.square(s.base_lin_vel[:, 0] - s.command[:, 0]) + jnp.square(s.base_lin_vel[:, 1] - s.command[:, 1])
    tracking = exp_kernel(vel_err, 0.25)
    upright = exp_kernel(jnp.sum(jnp.square(s.projected_gravity[:, :2]), axis=-1), 0.1)
    height = exp_kernel(jnp.square(s.base_height - 0.30), 0.005)
    action_rate = jnp.sum(jnp.square(s.action - s.last_action), axis=-1)
    total = 1.0 * tracking + 1.0 * gait + 0.5 * upright + 0.3 * height - 0.01 * action_rate
    return total, {"tracking": tracking, "gait": gait, "upright": upright, "height": height,
                   "action_rate": -0.01 * action_rate}
"""


def reward_format_text() -> str:
    """The compiler's own statement of the reward format (and its helpers)."""
    from maroesl_jax.rewards.compiler import reward_format_doc

    return reward_format_doc()


def reward_example_text(spec: GaitSpec | None = None) -> str:
    """Example code for the prompt: the reward template for `spec` (the video's gait estimate)."""
    try:
        from maroesl_jax.rewards import templates
    except ImportError:
        return FALLBACK_REWARD_EXAMPLE
    return templates.reward_source(spec or GaitSpec())
