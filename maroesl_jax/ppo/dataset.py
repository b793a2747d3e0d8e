"""The offline dataset: transitions recorded while PPO trains, for relabeling and IQL.

A `Dataset` is a flat pytree of rows [B, ...]. Datasets from several candidates and runs
concatenate with `concat_datasets`. `save_dataset`/`load_dataset` use one .npz file with a
JSON metadata entry (env params, gait clock, versions, counts).
"""

from __future__ import annotations

import datetime
import json
import os
from typing import Any, Sequence

import chex
import jax
import numpy as np
from flax import struct

from maroesl_jax.env.reward_state import FIELD_NAMES, RewardState
from maroesl_jax.fileio import atomic_savez, jsonable
from maroesl_jax.treeutil import checked

FORMAT_VERSION = 1
_ARRAY_FIELDS = (
    "obs",
    "privileged_obs",
    "action",
    "next_obs",
    "next_privileged_obs",
    "reward",
    "done",
    "terminated",
    "truncated",
    "candidate_id",
    "iteration",
    "source_id",
)


@struct.dataclass
class Dataset:
    """Transitions (one row per env per control step).

    obs [B, obs], privileged_obs [B, priv]: observations the action was taken at.
    action [B, A]: the action sent to the env (after PPO's optional action_clip).
    next_obs [B, obs], next_privileged_obs [B, priv]: the observation after the step, before
      any auto-reset (the true successor, also on the last step of an episode).
    reward [B]: the candidate's own reward-function total for this step (dt included, no
      termination penalty); `relabel` with the same function reproduces it.
    done, terminated, truncated [B] float32: episode end flags of this step.
    reward_state: RewardState [B, ...] after the step: what any reward function can be relabeled on.
    candidate_id [B] int32: which candidate's policy acted; iteration [B] int32: PPO iteration.
    source_id [B] int32: which run/dataset the row came from (set by concat_datasets).
    """

    obs: Any
    privileged_obs: Any
    action: Any
    next_obs: Any
    next_privileged_obs: Any
    reward: Any
    done: Any
    terminated: Any
    truncated: Any
    reward_state: RewardState
    candidate_id: Any
    iteration: Any
    source_id: Any

    def __len__(self) -> int:
        return int(self.reward.shape[0])

    @property
    def size(self) -> int:
        return len(self)

    def take(self, index) -> "Dataset":
        """Rows by index array, slice or boolean mask."""
        return jax.tree.map(lambda x: x[index], self)

    def for_candidate(self, k: int) -> "Dataset":
        return self.take(np.asarray(self.candidate_id) == k)


def to_numpy(ds: Dataset) -> Dataset:
    return jax.tree.map(np.asarray, jax.device_get(ds))


def flatten_rows(ds: Dataset) -> Dataset:
    """Merge all leading axes of `reward` into one row axis."""
    lead = np.ndim(ds.reward)
    return jax.tree.map(lambda x: np.reshape(np.asarray(x), (-1, *np.shape(x)[lead:])), ds)


def concat_datasets(datasets: Sequence[Dataset], tag_sources: bool = False) -> Dataset:
    """Concatenate rows. tag_sources=True sets source_id to the input's position in the list."""
    datasets = [d for d in datasets if d is not None]
    if not datasets:
        raise ValueError("concat_datasets needs at least one dataset")
    if tag_sources:
        datasets = [
            d.replace(source_id=np.full_like(np.asarray(d.source_id), i)) for i, d in enumerate(datasets)
        ]
    sizes = {(np.shape(d.obs)[1:], np.shape(d.privileged_obs)[1:], np.shape(d.action)[1:]) for d in datasets}
    if len(sizes) > 1:
        raise ValueError(f"cannot concatenate datasets with different obs/priv/action sizes: {sorted(sizes)}")
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], axis=0), *datasets)


def dataset_counts(ds: Dataset) -> dict:
    cid = np.asarray(ds.candidate_id)
    return dict(
        transitions=int(cid.shape[0]),
        per_candidate={int(k): int(n) for k, n in zip(*np.unique(cid, return_counts=True))},
        episodes_ended=int(np.sum(np.asarray(ds.done))),
        falls=int(np.sum(np.asarray(ds.terminated))),
    )


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("maroesl-jax", "jax", "mujoco", "mujoco-mjx", "flax", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def save_dataset(path: str, ds: Dataset, metadata: dict | None = None) -> str:
    """Write one .npz (uncompressed) holding the rows and a JSON `metadata` entry. Returns the path.

    metadata: anything JSON-able you want to keep (env params, gait spec, reward sources...);
    versions, counts, field names and sizes are added automatically.
    """
    if not path.endswith(".npz"):
        path = path + ".npz"
    ds = to_numpy(ds)
    meta = dict(
        format_version=FORMAT_VERSION,
        created=datetime.datetime.now(datetime.timezone.utc).isoformat(),
        versions=_versions(),
        counts=dataset_counts(ds),
        reward_state_fields=list(FIELD_NAMES),
        obs_size=int(ds.obs.shape[-1]),
        privileged_obs_size=int(ds.privileged_obs.shape[-1]),
        action_size=int(ds.action.shape[-1]),
        user=jsonable(metadata or {}),
    )
    arrays = {name: getattr(ds, name) for name in _ARRAY_FIELDS}
    arrays.update({f"reward_state/{name}": getattr(ds.reward_state, name) for name in FIELD_NAMES})
    # Atomic: a killed run never leaves a half-written file under the real name.
    atomic_savez(os.path.abspath(path), metadata=np.asarray(json.dumps(meta)), **arrays)
    return path


def load_dataset(path: str) -> tuple[Dataset, dict]:
    """(Dataset of numpy arrays, metadata dict) from save_dataset's file."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{path}: dataset format {meta.get('format_version')}, this code reads {FORMAT_VERSION}"
            )
        missing = [n for n in FIELD_NAMES if f"reward_state/{n}" not in z.files]
        if missing:
            raise ValueError(
                f"{path}: reward_state lacks fields {missing}; it was written by an older RewardState. "
                "Recollect the dataset or relabel it with the fields it has."
            )
        rs = RewardState(**{n: z[f"reward_state/{n}"] for n in FIELD_NAMES})
        ds = Dataset(reward_state=rs, **{n: z[n] for n in _ARRAY_FIELDS})
    _check_rows(path, ds, meta)
    return ds, meta


def _check_rows(path: str, ds: Dataset, meta: dict) -> None:
    """Every array holds one row per transition, and the widths are the metadata's."""
    n = len(ds)
    checked(
        chex.assert_tree_shape_prefix,
        ds,
        (n,),
        message=f"{path}: every array must have {n} rows (one per transition); the file is damaged or "
        "was not written by save_dataset",
    )
    for fields, key in (
        (("obs", "next_obs"), "obs_size"),
        (("privileged_obs", "next_privileged_obs"), "privileged_obs_size"),
        (("action",), "action_size"),
    ):
        width = meta.get(key)
        if width is not None:
            checked(
                chex.assert_shape,
                [getattr(ds, f) for f in fields],
                (n, int(width)),
                message=f"{path}: {' and '.join(fields)} must be [{n}, {width}] as the file's metadata "
                f"{key} says; the file is damaged or was not written by save_dataset",
            )
