"""Configuration of `maroesl learn` and `maroesl baseline-sds`: frozen dataclasses and presets.

Presets: "default" is the one-GPU setting; "tiny" runs the whole pipeline on a CPU in minutes
(the result does not walk). Overrides come from a JSON file (`--config`) and from
`--set section.field=value` flags, applied in that order; unknown keys raise a ValueError
that lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path
from typing import Any

import numpy as np

from maroesl_jax.iql.config import IQLConfig
from maroesl_jax.evaluation.judge_rollouts import EvalConfig
from maroesl_jax.ppo.config import DatasetConfig, PPOConfig
from maroesl_jax.ppo.networks import NetworkConfig

PRESETS = ("default", "tiny")
PHASE2_PICKS = ("judge", "agreement")
PHASE3_STARTS = ("better", "iql")


@dataclasses.dataclass(frozen=True)
class DesignConfig:
    """Who writes and who judges the rewards, and how many candidates per round (Algorithm 1)."""

    designer: str = "offline"
    """offline (built-in, no network) or vlm (needs vlm_config)."""
    judge: str = "offline"
    """offline or vlm."""
    vlm_config: str | None = None
    """Path to a VLMConfig JSON (base_url, model, api_key_env, ...); see docs/vlm.md."""
    phase1_rounds: int = 1
    """N1: rounds of online PPO candidates (each round is one population program)."""
    phase1_candidates: int = 3
    """K1: candidates per phase-1 round."""
    phase2_rounds: int = 1
    """N2: rounds of offline (IQL) candidates. One by default (issue 23): on the H100 and H200 runs
    of sessions 21-22 a second round cost about a minute and the final policy was a phase-1
    policy fine-tuned either way (benchmarks/RESULTS.md); 2 was the default before."""
    phase2_candidates: int = 4
    """K2: candidates per phase-2 round."""
    frames_k: int = 16
    """Frames the motion-aware selection keeps for the designer."""
    phase2_pick: str = "judge"
    """How a phase-2 round picks its best: judge (the judge's score of each IQL policy's rollouts,
    as in the paper) or agreement (the highest reward-judge agreement on the dataset, phase2.json's
    reward_agreement; the judge's score when it could not be measured). Measured against online
    PPO on one 8-candidate trot task (benchmarks/RESULTS.md): rho 0.57 for the judge, 0.71 for
    agreement, whose top-1 was right."""
    forward_speed: float | None = None
    """The Go2's commanded forward speed, m/s. None: from the video (its speed in body lengths per
    second times the Go2's body length). The body length read from optical flow is rough: on
    our rendered test clips the video's speed came out x0.55 to x1.6 of the truth
    (benchmarks/RESULTS.md), so set this where the target speed is known."""
    phase3_start: str = "better"
    """Which policy phase 3 fine-tunes under the best phase-2 reward: better (the phase-2 pick's IQL
    policy or the best phase-1 policy, whichever the judge rates higher on the same starts; stage
    phase3_start) or iql (always the IQL policy, as in the paper). Why "better": on the H100 runs of
    sessions 7-9 the best IQL policy judged 3 to 11 points below the phase-1 best and its fine-tune
    never caught up (benchmarks/RESULTS.md), so a fine-tune from IQL spent its minutes catching up.
    Without phase 2 phase 3 starts from the phase-1 best either way."""
    final_guard: bool = True
    """Judge the phase-3 fine-tune against the best phase-1 policy on the same starts and keep the
    better (ties: the fine-tune). False: the fine-tune is final, as in the paper's Algorithm 1."""


@dataclasses.dataclass(frozen=True)
class StopAtBar:
    """When a PPO population may stop before its iteration budget (phases 1 and 3, and every
    round of the SDS-style baseline alike, so that Table II stays a fair comparison)."""

    enabled: bool = True
    every: int = 100
    """Iterations between checks (rounded up to whole chunks)."""
    after: float = 0.4
    """Share of the iteration budget trained before the first check."""
    after_warm: float = 0.15
    """The same for a population that starts from a trained policy (phase 3's fine-tune), which
    starts near the bar: on the H200 trot of session 22 the fine-tune met it at its first check,
    iteration 120 of 300 (after 0.4), where the final pick kept it."""
    max_fall_rate: float = 0.0
    """Falls per episode allowed (the final evaluation's bar is none)."""
    min_gait_match: float = 0.93
    """Mean gait match to the clip's GaitSpec over the rollout envs."""
    min_gait_class: float = 0.9
    """Share of rollout envs whose measured gait class is the clip's."""
    max_speed_error: float = 0.2
    """|forward speed - command| / command."""
    laggard_gain: float | None = 0.01
    """A candidate that misses the bar at two checks in a row and is better by less than this
    than at its best earlier check (in gait match, gait class share and speed error, with no
    fewer falls) is a laggard.
    Once another candidate meets the bar, the population stops without waiting for its laggards:
    the judge picks among all of them anyway (session 21's pace waited 300 iterations on one
    stuck at 0.86-0.87 while the two others had met it). None: wait for every candidate."""

    def __post_init__(self):
        if self.every < 1 or not (0.0 <= self.after <= 1.0 and 0.0 <= self.after_warm <= 1.0):
            raise ValueError(
                f"stop_at_bar needs every >= 1 and 0 <= after, after_warm <= 1, got every={self.every}, "
                f"after={self.after}, after_warm={self.after_warm}"
            )
        if self.laggard_gain is not None and self.laggard_gain < 0:
            raise ValueError(f"stop_at_bar.laggard_gain must be >= 0 or None, got {self.laggard_gain}")

    def for_population(self, warm: bool) -> "StopAtBar":
        """The bar of a population: with after_warm as its `after` when it starts from a trained
        policy (warm)."""
        return dataclasses.replace(self, after=self.after_warm) if warm else self

    def first_check(self, num_iterations: int, chunk_iters: int) -> int:
        return max(chunk_iters, int(np.ceil(self.after * num_iterations / chunk_iters)) * chunk_iters)

    def is_check(self, iteration: int, num_iterations: int, chunk_iters: int) -> bool:
        """Whether to check after `iteration` (not at the end: the judge sees that anyway)."""
        first = self.first_check(num_iterations, chunk_iters)
        every = int(np.ceil(self.every / chunk_iters)) * chunk_iters
        return first <= iteration < num_iterations and (iteration - first) % every == 0

    def unmet(self, measured: dict) -> list[str]:
        """What of the bar a rollout's measurements miss ([] when it meets it)."""
        out = []
        if measured["fall_rate"] > self.max_fall_rate:
            out.append(f"falls {measured['falls']}")
        if measured["gait_match"] < self.min_gait_match:
            out.append(f"gait match {measured['gait_match']:.2f}")
        if measured["gait_class_fraction"] < self.min_gait_class:
            out.append(f"gait class {measured['gait_class_fraction']:.2f}")
        if measured["speed_error"] > self.max_speed_error:
            out.append(f"speed error {measured['speed_error']:.2f}")
        return out

    def laggards(self, misses: dict, measured: dict, earlier: list[dict]) -> list[str]:
        """The candidates of this check that are laggards (see laggard_gain): they missed the bar
        here and at the previous check, and are no better than at their best earlier check (gait
        match and gait class by laggard_gain, the speed error by as much, falls by one). Against
        the best, not the last: a gait match of 0.89, 0.81, 0.85 at three checks (an H100 pace,
        session 23) had gained nothing. misses, measured: this check's, per candidate id;
        earlier: the log entries of the earlier checks, oldest first."""
        if self.laggard_gain is None or not earlier:
            return []
        g = self.laggard_gain

        def best(cid: str) -> dict:
            seen = [c["measured"][cid] for c in earlier if cid in c.get("measured", {})]
            return dict(
                gait_match=max(m["gait_match"] for m in seen),
                gait_class_fraction=max(m["gait_class_fraction"] for m in seen),
                speed_error=min(m["speed_error"] for m in seen),
                falls=min(m["falls"] for m in seen),
            )

        def gained(now: dict, then: dict) -> bool:
            return (
                now["gait_match"] - then["gait_match"] >= g
                or now["gait_class_fraction"] - then["gait_class_fraction"] >= g
                or then["speed_error"] - now["speed_error"] >= g
                or now["falls"] < then["falls"]
            )

        last_miss, last = earlier[-1].get("misses", {}), earlier[-1].get("measured", {})
        return [
            cid
            for cid, miss in misses.items()
            if miss and last_miss.get(cid) and cid in last and not gained(measured[cid], best(cid))
        ]


@dataclasses.dataclass(frozen=True)
class LearnConfig:
    """Everything `learn` needs besides the video."""

    preset: str = "default"
    seed: int = 0
    design: DesignConfig = DesignConfig()
    env: dict = dataclasses.field(default_factory=dict)
    """Overrides of EnvParams (maroesl_jax.env.params.make_params), e.g. {"kp": 45}."""
    phase1: PPOConfig = PPOConfig()
    """Online PPO of the phase-1 candidates (dataset collection on)."""
    iql: IQLConfig = IQLConfig()
    """Offline training of the phase-2 candidates."""
    finetune: PPOConfig = PPOConfig()
    """Phase 3: PPO fine-tune of the best IQL policy."""
    handoff_std: str | float = "phase1"
    """Phase 3's starting std per joint: "phase1" caps the IQL policy's std at the phase-1 best
    policy's (IQL fits it to all of the dataset's actions, early exploration included: about 0.7
    against 0.15-0.38 for trained trot and bound PPO policies), "iql" keeps IQL's own, a number
    caps it at that. Without phase 2 (design.phase2_rounds=0) phase 3 starts from the phase-1 policy
    itself and this is not used."""
    eval: EvalConfig = EvalConfig()
    """Rollouts shown to the judge (phases 1 and 2)."""
    stop_at_bar: StopAtBar = StopAtBar()
    """Stop a PPO population (phase 1, phase 3, SDS rounds) once every candidate meets the bar."""
    final_episodes: int = 10
    """Final evaluation: episodes of final_episode_s each (the issue's 10 x 20 s)."""
    final_episode_s: float = 20.0
    render: bool = True
    """Render the final rollout video and judge grids (needs an OpenGL backend)."""
    video_seconds: float = 6.0
    """Length of the final rollout video. It is cut from the first evaluation episode, so at
    most final_episode_s."""
    sim2sim: bool = True
    """After the final evaluation, run the final policy in CPU MuJoCo on the full-collision
    model with training randomization and pushes (final_episodes x final_episode_s on the host
    CPU; about 9 s on the H100 host's): final/sim2sim.json, the summary and the
    report; then the same on MuJoCo Menagerie's Go2 (final/sim2sim_menagerie.json; skipped, saying
    where it looked, without ../shared/reference/menagerie_go2/ or $MAROESL_MENAGERIE_GO2). Its time
    counts in the final-evaluation phase; a failure is printed and recorded, not raised (delete
    stages/final_sim2sim.json or stages/final_sim2sim_menagerie.json to retry it on a rerun)."""

    precompile: bool = True
    """Build later stages' programs in the background while earlier stages run (the first round's
    and later rounds' PPO programs, phase 2's IQL program, the evaluation rollouts), so that each
    stage loads its program from the persistent compilation cache (pipeline/precompile.py). Off:
    each stage compiles its own."""

    def phase1_dataset_rows(self) -> int:
        """The most transitions the phase-1 rounds can collect: phase 2 pads its datasets to this
        size, which a run that stops at the bar falls short of by how early it stopped."""
        return self.design.phase1_rounds * self.design.phase1_candidates * self.phase1.max_dataset_rows

    def judge_population(self) -> int:
        """How many policies every judge's rollout runs at once (evaluate_policies' pad_to): the
        largest round's candidates, and phase 3's two, so that the judges, the bar checks and
        phase 2 share one rollout program."""
        d = self.design
        return max(d.phase1_candidates, d.phase2_candidates, 2)

    def sds_ppo(self) -> PPOConfig:
        """PPO of every SDS-style round: phase 1's, without the dataset that only phase 2 reads."""
        return dataclasses.replace(
            self.phase1, dataset=dataclasses.replace(self.phase1.dataset, collect=False)
        )

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {self.preset!r}")
        d = self.design
        for name in ("phase1_rounds", "phase1_candidates", "phase2_candidates", "frames_k"):
            if getattr(d, name) < 1:
                raise ValueError(f"design.{name} must be >= 1, got {getattr(d, name)}")
        if d.phase2_rounds < 0:
            raise ValueError(
                "design.phase2_rounds must be >= 0 (0 skips phase 2 and fine-tunes the phase-1 best)"
            )
        v = d.forward_speed
        if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 < v <= 1.5):
            raise ValueError(
                f"design.forward_speed must be a speed in (0, 1.5] m/s (what a Go2 gait can command), "
                f"or null for the video's, got {v!r}"
            )
        if d.phase2_pick not in PHASE2_PICKS:
            raise ValueError(
                f"design.phase2_pick must be one of {', '.join(PHASE2_PICKS)}, got {d.phase2_pick!r}"
            )
        if d.phase3_start not in PHASE3_STARTS:
            raise ValueError(
                f"design.phase3_start must be one of {', '.join(PHASE3_STARTS)}, got {d.phase3_start!r}"
            )
        for role in ("designer", "judge"):
            if getattr(d, role) not in ("offline", "vlm"):
                raise ValueError(f"design.{role} must be 'offline' or 'vlm', got {getattr(d, role)!r}")
        if (d.designer == "vlm" or d.judge == "vlm") and not d.vlm_config:
            raise ValueError(
                "a VLM designer or judge needs design.vlm_config (a VLMConfig JSON file); "
                "see docs/vlm.md, or use --designer offline --judge offline"
            )
        if not (
            self.handoff_std in ("phase1", "iql")
            or (
                isinstance(self.handoff_std, (int, float))
                and not isinstance(self.handoff_std, bool)
                and 0 < self.handoff_std < float("inf")
            )
        ):
            raise ValueError(f'handoff_std must be "phase1", "iql" or a std > 0, got {self.handoff_std!r}')
        self.iql.check_ppo_compatible(self.finetune)


def _default_preset() -> LearnConfig:
    net = NetworkConfig()
    phase1 = PPOConfig(
        num_envs=2048,
        num_iterations=500,
        chunk_iters=10,
        checkpoint_every=50,
        network=net,
        dataset=DatasetConfig(collect=True, every=5, env_fraction=0.125),
    )
    finetune = PPOConfig(
        num_envs=4096,
        num_iterations=300,
        chunk_iters=10,
        checkpoint_every=50,
        network=net,
        value_warmup_iters=10,
        anchor="kl",
        anchor_coef=0.1,
        learning_rate=3e-4,
    )
    # 50k steps (100k before issue 23): on the H200 trot the Q, V and actor losses were flat from
    # about 30k steps on, and the actor's learning rate decays to 0 over num_steps either way.
    iql = IQLConfig(network=net, num_steps=50_000, chunk_steps=5_000)
    return LearnConfig(
        preset="default",
        phase1=phase1,
        iql=iql,
        finetune=finetune,
        eval=EvalConfig(n_envs=16, episode_s=10.0),
    )


def _tiny_preset() -> LearnConfig:
    net = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32))
    phase1 = PPOConfig.tiny(
        num_envs=8,
        unroll_length=8,
        num_iterations=2,
        chunk_iters=2,
        checkpoint_every=2,
        network=net,
        dataset=DatasetConfig(collect=True, every=1, env_fraction=1.0),
    )
    finetune = PPOConfig.tiny(
        num_envs=8,
        unroll_length=8,
        num_iterations=2,
        chunk_iters=2,
        checkpoint_every=2,
        network=net,
        value_warmup_iters=1,
    )
    iql = IQLConfig.tiny(network=net, num_steps=40, chunk_steps=20)
    return LearnConfig(
        preset="tiny",
        design=DesignConfig(phase1_candidates=2, phase2_candidates=2, phase2_rounds=1, frames_k=8),
        env={"episode_length": 50},
        phase1=phase1,
        iql=iql,
        finetune=finetune,
        eval=EvalConfig(n_envs=2, episode_s=1.0, warmup_s=0.2, render=False),
        final_episodes=2,
        final_episode_s=1.0,
        render=False,
        video_seconds=1.0,
    )


def preset(name: str) -> LearnConfig:
    if name == "default":
        return _default_preset()
    if name == "tiny":
        return _tiny_preset()
    raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")


# ------------------------------------------------------------------ overrides


def _number_hint(hint: Any) -> Any:
    """int or float for `int`, `float`, `int | None` and `float | None` hints; else the hint."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if len(args) == 1 and args[0] in (int, float) else hint


def _coerce(value: Any, hint: Any, where: str) -> Any:
    hint = _number_hint(hint) if value is not None else hint
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(value, dict):
        return None  # handled by the caller (nested section)
    if hint is int and (isinstance(value, bool) or isinstance(value, float) and not value.is_integer()):
        # A fraction (or true/false) would pass the dataclasses and fail deep inside a JAX program.
        raise ValueError(f"{where}: expected an integer, got {value!r}")
    if hint is int and isinstance(value, float):
        return int(value)  # 1e3 from JSON
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (int, float) and isinstance(value, str):
        try:
            return hint(value)
        except ValueError:
            kind = "an integer" if hint is int else "a number"
            raise ValueError(f"{where}: expected {kind}, got {value!r}") from None
    if hint is bool and isinstance(value, str):
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{where}: expected true/false, got {value!r}")
    if origin is tuple and isinstance(value, (list, str)):
        items = value.split(",") if isinstance(value, str) else value
        args = typing.get_args(hint)
        elem = args[0] if args else float
        return tuple(elem(v) if elem in (int, float) else v for v in items)
    return value


def apply_overrides(obj: Any, overrides: dict, where: str = "config") -> Any:
    """A copy of dataclass `obj` with nested dict overrides applied (validated by the dataclasses)."""
    hints = typing.get_type_hints(type(obj))
    fields = {f.name for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            raise ValueError(f"unknown key {where}.{key}; valid keys: {', '.join(sorted(fields))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"{where}.{key} is a section; give a dict of its fields")
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        elif isinstance(current, dict):
            changes[key] = {**current, **value} if isinstance(value, dict) else value
        else:
            changes[key] = _coerce(value, hints.get(key), f"{where}.{key}")
    try:
        return dataclasses.replace(obj, **changes)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from e


def parse_set_flags(flags: list[str]) -> dict:
    """["phase1.num_envs=1024", "design.designer=vlm"] -> nested dict (values as strings)."""
    out: dict = {}
    for flag in flags or []:
        if "=" not in flag:
            raise ValueError(f"--set expects section.field=value, got {flag!r}")
        path, value = flag.split("=", 1)
        node = out
        parts = path.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        try:
            node[parts[-1]] = json.loads(value)
        except json.JSONDecodeError:
            node[parts[-1]] = value
    return out


def _deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def resolve_config(
    preset_name: str = "default", config_file: str | None = None, sets: list[str] | None = None, **top
) -> LearnConfig:
    """Preset, then the JSON file, then --set flags, then the top-level design flags (e.g.
    designer=, vlm_config=), merged into one set of overrides and validated once."""
    overrides: dict = {}
    if config_file:
        path = Path(config_file)
        if not path.exists():
            raise ValueError(f"config file {config_file} does not exist")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"config file {config_file} is not valid JSON: {e}") from e
        if not isinstance(data, dict):
            raise ValueError(f"config file {config_file} must hold a JSON object of sections")
        data.pop("preset", None)
        overrides = _deep_merge(overrides, data)
    if sets:
        overrides = _deep_merge(overrides, parse_set_flags(sets))
    design = {k: v for k, v in top.items() if v is not None}
    if design:
        overrides = _deep_merge(overrides, {"design": design})
    return apply_overrides(preset(preset_name), overrides) if overrides else preset(preset_name)


def config_to_dict(cfg: LearnConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=repr))


def config_from_dict(d: dict) -> LearnConfig:
    d = dict(d)
    base = preset(d.pop("preset", "default"))
    return apply_overrides(base, d)
