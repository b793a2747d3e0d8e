"""Orbax checkpoints of the whole train state, and policy files for warm starts.

Train checkpoints: <dir>/<iteration>/{state, meta} via orbax's CheckpointManager. The state
holds params, Adam state, learning rates, normalizers, env states, keys and counters, so a
killed run resumes exactly where its last checkpoint was written.

Policy files (`save_policy`/`load_policy`): <dir>/{params (orbax), policy.json}: the actor
params, the obs normalizer and the NetworkConfig that built them. The IQL stage writes its
actor this way and PPO fine-tuning reads it back.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from maroesl_jax.fileio import atomic_write_text, jsonable
from maroesl_jax.ppo.networks import NetworkConfig, Policy
from maroesl_jax.ppo.normalizer import NormalizerState

POLICY_FORMAT = 1


class Checkpointer:
    """Save/restore TrainStates by iteration number, keeping the newest `max_to_keep`."""

    def __init__(self, directory: str, max_to_keep: int = 3):
        self.directory = os.path.abspath(directory)
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "meta"))

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict | None = None) -> None:
        """Write (and wait for) checkpoint `step`. meta must be JSON-able."""
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_pack(state)), meta=ocp.args.JsonSave(meta or {})
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def restore(self, target: Any, step: int | None = None) -> tuple[Any, dict]:
        """(state, meta) of checkpoint `step` (default: the latest). target: the state or its
        abstract shapes (Trainer.abstract_state()), giving the tree structure to restore into."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        out = self._manager.restore(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(_pack(abstract)), meta=ocp.args.JsonRestore()
            ),
        )
        return _unpack(out["state"], abstract), dict(out["meta"] or {})

    def clear(self) -> None:
        """Delete every checkpoint (a run that starts over must not keep an older attempt's)."""
        for step in self.all_steps():
            self._manager.delete(step)

    def close(self) -> None:
        self._manager.close()


def _pack(tree: Any) -> dict:
    """Leaves by index, without zero-size arrays (orbax refuses those; mjx.Data has some)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:05d}": x for i, x in enumerate(leaves) if int(np.prod(x.shape)) > 0}


def _unpack(packed: dict, abstract: Any) -> Any:
    leaves, treedef = jax.tree.flatten(abstract)
    # Through numpy: orbax returns *committed* arrays, which would make train_chunk compile again
    # (fresh states are uncommitted jit outputs).
    out = [
        jax.numpy.asarray(np.asarray(packed[f"{i:05d}"]))
        if int(np.prod(a.shape)) > 0
        else jax.numpy.zeros(a.shape, a.dtype)
        for i, a in enumerate(leaves)
    ]
    return jax.tree.unflatten(treedef, out)


def start_manifest(path: str, name: str) -> str:
    """Make directory `path` and remove a stale manifest `name` in it (an old one must not vouch
    for half-overwritten files); returns the manifest's path, to be written last."""
    os.makedirs(path, exist_ok=True)
    info_file = os.path.join(path, name)
    if os.path.exists(info_file):
        os.remove(info_file)
    return info_file


def write_manifest(info_file: str, info: dict) -> None:
    """Written last and atomically: the manifest's presence means the files beside it are complete."""
    atomic_write_text(info_file, json.dumps(jsonable(info), indent=1))


def read_manifest(path: str, name: str, fmt: int, what: str, writer: str) -> dict:
    """The JSON manifest `name` of a saved directory, checked for presence and format."""
    info_file = os.path.join(path, name)
    if not os.path.exists(info_file):
        raise FileNotFoundError(f"{path} is not a saved {what} (no {name}); write one with {writer}")
    with open(info_file) as f:
        info = json.load(f)
    if info.get("format") != fmt:
        raise ValueError(f"{path}: {what} format {info.get('format')}, this code reads {fmt}")
    return info


def save_tree(path: str, tree: Any) -> None:
    """A pytree of arrays to an orbax directory (overwriting)."""
    tree = jax.tree.map(np.asarray, jax.device_get(tree))
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(path, tree, force=True)


def restore_tree(path: str) -> Any:
    with ocp.StandardCheckpointer() as ckptr:
        return ckptr.restore(path)


def save_policy(path: str, policy: Policy, metadata: dict | None = None) -> str:
    """Write a Policy to directory `path` (overwriting). Returns the path."""
    path = os.path.abspath(path)
    info_file = start_manifest(path, "policy.json")
    save_tree(
        os.path.join(path, "params"),
        {
            "actor_params": policy.actor_params,
            "obs_norm": {
                "mean": policy.obs_norm.mean,
                "var": policy.obs_norm.var,
                "count": policy.obs_norm.count,
            },
        },
    )
    write_manifest(
        info_file,
        dict(
            format=POLICY_FORMAT,
            network=dataclasses.asdict(policy.net),
            action_size=policy.action_size,
            obs_size=int(np.shape(policy.obs_norm.mean)[-1]),
            user=metadata or {},
        ),
    )
    return path


def load_policy(path: str) -> tuple[Policy, dict]:
    """(Policy, user metadata) from save_policy's directory."""
    path = os.path.abspath(path)
    info = read_manifest(
        path, "policy.json", POLICY_FORMAT, "policy", "maroesl_jax.ppo.checkpoint.save_policy"
    )
    net_d = dict(info["network"])
    net_d["actor_hidden"] = tuple(net_d["actor_hidden"])
    net_d["critic_hidden"] = tuple(net_d["critic_hidden"])
    net = NetworkConfig(**net_d)
    tree = restore_tree(os.path.join(path, "params"))
    norm = NormalizerState(**{k: np.asarray(v) for k, v in tree["obs_norm"].items()})
    actor = jax.tree.map(np.asarray, tree["actor_params"])
    policy = Policy(actor_params=actor, obs_norm=norm, net=net, action_size=int(info["action_size"]))
    return policy, info.get("user", {})
