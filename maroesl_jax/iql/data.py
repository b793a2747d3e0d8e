"""The phase-1 dataset as IQL reads it: one shared device copy plus K reward rows.

    rewards = relabel_rewards(dataset, reward_fns)          # [K, N], one jitted call
    data, stats = make_device_data(dataset, rewards, cfg)    # DeviceData on device, DataStats

Observations are normalized once, here, with statistics of the dataset itself (the same
`normalize` PPO applies, clip included), so the K learners read ready inputs and the
exported policy carries exactly these statistics. Rewards are made comparable per
candidate: the termination penalty is applied, then each row is multiplied by its own scale
(`IQLConfig.reward_norm`); no offset is added, because with falls ending episodes an offset
would change how much surviving is worth. The scale is kept so the exported V can be put
back into PPO's reward units.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from maroesl_jax.iql.config import IQLConfig
from maroesl_jax.ppo.dataset import Dataset
from maroesl_jax.ppo.normalizer import NormalizerState, normalize

_DEGENERATE = 1e-8


@struct.dataclass
class DeviceData:
    """What the learners sample from. N transitions, K candidates.

    obs [N, obs]: normalized policy obs; privileged_obs / next_privileged_obs [N, priv]:
    normalized critic inputs at s and s' (s' is the true successor, also at an episode end);
    action [N, A]; mask [N] float32: 1 - terminated (0 only for falls, so truncations
    bootstrap); rewards [K, N]: normalized rewards of each candidate.
    valid: int32 scalar, the rows [0, valid) that hold transitions; the rest is padding (`padded`),
    which nothing samples. None: every row.
    """

    obs: jax.Array
    privileged_obs: jax.Array
    action: jax.Array
    next_privileged_obs: jax.Array
    mask: jax.Array
    rewards: jax.Array
    valid: jax.Array | None = None

    @property
    def num_transitions(self) -> int:
        return int(self.mask.shape[0]) if self.valid is None else int(self.valid)

    @property
    def num_rows(self) -> int:
        """Rows of the arrays, padding included."""
        return int(self.mask.shape[0])

    def with_valid(self) -> "DeviceData":
        """The same data with `valid` set (every row, where it was None)."""
        if self.valid is not None:
            return self
        return self.replace(valid=jnp.asarray(self.num_rows, jnp.int32))

    def padded(self, rows: int) -> "DeviceData":
        """The data in arrays of `rows` rows (>= its own), zeros after the transitions.

        A phase-1 run that stops at the bar keeps fewer transitions than its budget allows, by
        how early it stopped; IQL's program depends on the row count, so at its own size each
        dataset compiled a program of its own. Padded to the budget's size, every dataset of one
        setup shares one program, which can also be compiled before the dataset exists."""
        if rows < self.num_rows:
            raise ValueError(f"cannot pad {self.num_rows} rows down to {rows}")
        return DeviceData(
            obs=pad_rows(self.obs, rows),
            privileged_obs=pad_rows(self.privileged_obs, rows),
            action=pad_rows(self.action, rows),
            next_privileged_obs=pad_rows(self.next_privileged_obs, rows),
            mask=pad_rows(self.mask, rows),
            rewards=pad_rows(self.rewards, rows, axis=1),
            valid=jnp.asarray(self.num_transitions, jnp.int32),
        )

    @property
    def num_candidates(self) -> int:
        return int(self.rewards.shape[0])

    def select(self, candidates: Sequence[int]) -> "DeviceData":
        """The same shared data with only some candidates' reward rows."""
        return self.replace(rewards=self.rewards[np.asarray(candidates, dtype=np.int32)])


def pad_rows(x: jax.Array, rows: int, axis: int = 0) -> jax.Array:
    """x with zeros appended along `axis` up to `rows` (x itself where it has that many)."""
    extra = rows - x.shape[axis]
    if extra <= 0:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, extra)
    return jnp.pad(x, widths)


@dataclasses.dataclass
class DataStats:
    """Statistics fixed at data preparation; they travel with the exported policy.

    obs_norm / privileged_norm: dataset mean and variance (count = N) of obs / privileged obs.
    reward_scale [K]: normalized reward = reward_scale * (reward - termination_penalty * terminal).
    reward_summary: per candidate, the raw reward's mean, std, p5, p95 and a note on degenerate rows.
    """

    obs_norm: NormalizerState
    privileged_norm: NormalizerState
    reward_scale: np.ndarray
    reward_summary: list[dict]
    transitions: int
    terminals: int
    truncations: int
    obs_clip: float

    def select(self, candidates: Sequence[int]) -> "DataStats":
        idx = [int(k) for k in candidates]
        return dataclasses.replace(
            self, reward_scale=self.reward_scale[idx], reward_summary=[self.reward_summary[k] for k in idx]
        )

    def to_dict(self) -> dict:
        return dict(
            transitions=self.transitions,
            terminals=self.terminals,
            truncations=self.truncations,
            obs_clip=self.obs_clip,
            reward_scale=[float(s) for s in self.reward_scale],
            reward_summary=self.reward_summary,
        )


# --- observations --------------------------------------------------------------------------------


@jax.jit
def _count_nonfinite(x: jax.Array) -> jax.Array:
    return jnp.sum(~jnp.isfinite(x))


@jax.jit
def _column_stats(x: jax.Array) -> tuple[NormalizerState, jax.Array]:
    """(mean / variance of the rows of x [N, D], number of non-finite entries), on x's device."""
    mean = jnp.mean(x, axis=0)
    var = jnp.mean(jnp.square(x - mean), axis=0)  # two passes: float32 stays accurate at millions of rows
    return (
        NormalizerState(mean=mean, var=var, count=jnp.asarray(x.shape[0], jnp.float32)),
        _count_nonfinite(x),
    )


def _stats(x: Any) -> NormalizerState:
    return _column_stats(jnp.asarray(x, jnp.float32).reshape(-1, np.shape(x)[-1]))[0]


def dataset_normalizers(ds: Dataset) -> tuple[NormalizerState, NormalizerState]:
    """(obs normalizer, privileged-obs normalizer) from the dataset's own rows."""
    return _stats(ds.obs), _stats(ds.privileged_obs)


# --- rewards -------------------------------------------------------------------------------------


def relabel_rewards(ds: Dataset, reward_fns: Sequence[Callable] | Callable) -> np.ndarray:
    """[K, N] reward totals of K reward functions on the dataset's stored RewardStates.

    Compiled rewards (`maroesl_jax.rewards.compile_reward`) go through the reward issue's
    one-call `relabel`; plain callables s -> (total, components) are jitted one by one.
    """
    fns = (
        [reward_fns]
        if callable(reward_fns) and not isinstance(reward_fns, (list, tuple))
        else list(reward_fns)
    )
    if not fns:
        raise ValueError("relabel_rewards needs at least one reward function")
    from maroesl_jax.rewards.compiler import RewardFn

    if all(isinstance(f, RewardFn) for f in fns):
        from maroesl_jax.rewards.relabel import relabel

        return np.asarray(relabel(ds.reward_state, fns, with_components=False).totals, dtype=np.float32)
    states = jax.tree.map(jnp.asarray, ds.reward_state)
    return np.stack([np.asarray(jax.jit(lambda s, f=f: f(s)[0])(states), dtype=np.float32) for f in fns])


def _scale_from(spread: float, std: float, method: str, target: float) -> tuple[float, str]:
    """(scale, note) from one candidate's step-reward spread (p95 - p5) and std."""
    if method == "none":
        return 1.0, ""
    if method == "step_spread":
        if spread > _DEGENERATE:
            return target / spread, ""
        if std > _DEGENERATE:  # most steps equal (e.g. a sparse reward): fall back to the std
            return target / std, "p95 - p5 is 0 (sparse reward); scaled by the std instead"
        return 1.0, "the reward is constant on the dataset; left unscaled (IQL cannot tell actions apart)"
    if method == "std":
        if std > _DEGENERATE:
            return target / std, ""
        return 1.0, "the reward is constant on the dataset; left unscaled (IQL cannot tell actions apart)"
    raise ValueError(f"unknown reward normalisation {method!r}; choose step_spread, std or none")


def reward_scale(rewards: np.ndarray, method: str, target: float = 1.0) -> tuple[float, str]:
    """(scale, note) for one candidate's per-step rewards [N]; see IQLConfig.reward_norm."""
    r = np.asarray(rewards, dtype=np.float64)
    p5, p95 = np.percentile(r, [5.0, 95.0]) if r.size else (0.0, 0.0)
    return _scale_from(float(p95 - p5), float(r.std()) if r.size else 0.0, method, target)


@functools.partial(jax.jit, static_argnames=("penalty",))
def _shape_rewards(r: jax.Array, term: jax.Array, penalty: float) -> tuple[jax.Array, dict]:
    """shaped = r - penalty * terminated [K, N] and each row's statistics, on the device.

    The scale statistics (spread, std) are measured on non-terminal steps: otherwise a dataset
    with many falls would put the (shared) penalty into p5 and shrink the scale of candidates
    with small per-step rewards.
    """
    shaped = r - penalty * term[None]
    alive = jnp.where(jnp.any(term == 0), term == 0, True)
    on_alive = jnp.where(alive[None], shaped, jnp.nan)
    p5_alive, p95_alive = jnp.nanpercentile(on_alive, jnp.array([5.0, 95.0]), axis=1)
    p5, p95 = jnp.percentile(shaped, jnp.array([5.0, 95.0]), axis=1)
    # A constant row must read as constant: float32 rounding leaves ~1e-7 in nanstd, which a 1e-8
    # threshold would take for a sparse reward and scale by 1e7.
    constant = jnp.nanmax(on_alive, axis=1) == jnp.nanmin(on_alive, axis=1)
    std_alive = jnp.where(constant, 0.0, jnp.nanstd(on_alive, axis=1))
    stats = dict(
        spread=p95_alive - p5_alive,
        std_alive=std_alive,
        mean=jnp.mean(shaped, axis=1),
        std=jnp.std(shaped, axis=1),
        p5=p5,
        p95=p95,
        nonfinite=jnp.sum(~jnp.isfinite(r), axis=1),
    )
    return shaped, stats


def _device_rewards(
    rewards: Any, terminated: Any, cfg: IQLConfig
) -> tuple[jax.Array, np.ndarray, list[dict]]:
    """(normalized rewards [K, N] float32 on the device, scales [K], per-candidate summaries)."""
    term = jnp.asarray(terminated, jnp.float32).reshape(-1)
    r = jnp.asarray(rewards, jnp.float32)
    if r.ndim == 1:
        r = r[None]
    if r.ndim != 2 or r.shape[1] != term.shape[0]:
        raise ValueError(
            f"rewards must be [K, N] with N = {term.shape[0]} dataset transitions, got shape "
            f"{np.shape(rewards)}; relabel the same dataset (relabel_rewards(dataset, fns))"
        )
    shaped, stats = _shape_rewards(r, term, float(cfg.termination_penalty))
    stats = {name: np.asarray(v, dtype=np.float64) for name, v in jax.device_get(stats).items()}
    bad = [k for k in range(r.shape[0]) if stats["nonfinite"][k] > 0]
    if bad:
        raise ValueError(
            f"reward rows {bad} contain NaN/inf ({int(stats['nonfinite'][bad[0]])} entries in row "
            f"{bad[0]}); fix the reward code (it must be finite on every stored RewardState) or drop "
            "those candidates"
        )
    scales, summaries = [], []
    for k in range(r.shape[0]):
        scale, note = _scale_from(
            float(stats["spread"][k]), float(stats["std_alive"][k]), cfg.reward_norm, cfg.reward_norm_target
        )
        scales.append(scale)
        summaries.append(
            dict(
                mean=float(stats["mean"][k]),
                std=float(stats["std"][k]),
                p5=float(stats["p5"][k]),
                p95=float(stats["p95"][k]),
                scale=float(scale),
                note=note,
            )
        )
    scales = np.asarray(scales, dtype=np.float64)
    return shaped * jnp.asarray(scales, jnp.float32)[:, None], scales, summaries


def prepare_rewards(
    rewards: Any, terminated: Any, cfg: IQLConfig
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """(normalized rewards [K, N] float32, scales [K], per-candidate summaries).

    normalized = scale_k * (reward - termination_penalty * terminated), scale_k from the
    candidate's non-terminal steps (IQLConfig.reward_norm). Computed on the default device.
    """
    norm, scales, summaries = _device_rewards(rewards, terminated, cfg)
    return np.asarray(norm), scales, summaries


# --- the device view -----------------------------------------------------------------------------


def _check_shapes(ds: Dataset) -> int:
    n = len(ds)
    if n == 0:
        raise ValueError(
            "the dataset is empty; collect phase-1 transitions with PPOConfig(dataset="
            "DatasetConfig(collect=True)) first"
        )
    for name in ("obs", "privileged_obs", "action", "next_privileged_obs"):
        shape = np.shape(getattr(ds, name))
        if len(shape) != 2 or shape[0] != n:
            raise ValueError(
                f"dataset.{name} must be [N, d] with N = {n}, got {shape}; "
                "flatten it first (maroesl_jax.ppo.dataset.flatten_rows)"
            )
    if np.shape(ds.next_privileged_obs) != np.shape(ds.privileged_obs):
        raise ValueError("dataset.next_privileged_obs and privileged_obs differ in shape")
    return n


def _upload_checked(
    ds: Dataset, name: str, with_stats: bool = True
) -> tuple[jax.Array, NormalizerState | None]:
    """dataset.<name> as float32 on the device, with its column statistics if asked; NaN/inf is refused."""
    x = jnp.asarray(getattr(ds, name), jnp.float32)
    stats, bad = _column_stats(x) if with_stats else (None, _count_nonfinite(x))
    if int(bad):
        raise ValueError(
            f"dataset.{name} has {int(bad)} NaN/inf entries; drop those rows (dataset.take(mask)) before IQL"
        )
    return x, stats


def make_device_data(
    ds: Dataset, rewards: Any, cfg: IQLConfig, rows: int | None = None
) -> tuple[DeviceData, DataStats]:
    """Normalize and move the dataset to the default device (see the module docstring).

    Everything past the upload (statistics, finiteness checks, reward scales) runs on the
    device: on millions of rows host NumPy took seconds (session 5: 11.5 s for 4M rows).
    rows: pad the arrays to this many rows (DeviceData.padded), each as it is made; a dataset
    with more rows keeps its own size (a note on stderr says so). The statistics are the
    transitions' own.
    """
    n = _check_shapes(ds)
    if rows is not None and rows < n:
        print(
            f"[iql] the dataset has {n} rows, more than the {rows} it is padded to: IQL compiles a "
            "program for its own size",
            file=sys.stderr,
        )
        rows = None
    fit = (lambda x, axis=0: x) if rows is None else functools.partial(pad_rows, rows=rows)
    terminated = jnp.asarray(ds.terminated, jnp.float32).reshape(-1)
    norm_r, scales, summaries = _device_rewards(rewards, terminated, cfg)
    clip = cfg.network.obs_clip
    norm = jax.jit(lambda st, x: normalize(st, x, clip=clip))
    # Each raw array is dropped as soon as its normalized copy exists: one extra copy at a time.
    obs, obs_norm = _upload_checked(ds, "obs")
    obs = fit(norm(obs_norm, obs))
    priv, priv_norm = _upload_checked(ds, "privileged_obs")
    priv = fit(norm(priv_norm, priv))
    # next_privileged_obs shares priv's normalizer and actions are not normalized: no statistics.
    next_priv = fit(norm(priv_norm, _upload_checked(ds, "next_privileged_obs", with_stats=False)[0]))
    action, _ = _upload_checked(ds, "action", with_stats=False)
    if cfg.action_clip is not None:
        action = jnp.clip(action, -cfg.action_clip, cfg.action_clip)
    data = DeviceData(
        obs=obs,
        privileged_obs=priv,
        action=fit(action),
        next_privileged_obs=next_priv,
        mask=fit(1.0 - terminated),
        rewards=fit(norm_r, axis=1),
        valid=None if rows is None else jnp.asarray(n, jnp.int32),
    )
    stats = DataStats(
        obs_norm=obs_norm,
        privileged_norm=priv_norm,
        reward_scale=scales,
        reward_summary=summaries,
        transitions=n,
        terminals=int(jnp.sum(terminated)),
        truncations=int(np.asarray(ds.truncated, dtype=np.float32).sum()),
        obs_clip=float(clip),
    )
    return data, stats
