"""A fingerprint of PPO's numbers on the toy env: two tiny chunks with fixed keys, reduced to the
sum and first element of every state and dataset leaf plus every metric. Refactors of
maroesl_jax.ppo.train must keep it bit-for-bit (test_ppo_fingerprint.py checks it on CPU).

    PYTHONPATH=. python tests/ppo_fingerprint.py [--moved]
    # records this environment's fingerprint in tests/data/ppo_fingerprint.json (on the CPU);
    # --moved, for a change meant to move the numbers, keeps only that one
"""

from __future__ import annotations

import json
import os
import re
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the stored numbers are the CPU's

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
import ppo_toy_env as toy  # noqa: E402

from maroesl_jax import ppo  # noqa: E402

PATH = os.path.join(os.path.dirname(__file__), "data", "ppo_fingerprint.json")


def forward_reward(s):
    r = s.base_lin_vel[..., 0] * s.dt
    return r, {"forward": r}


def still_reward(s):
    r = -jnp.sum(s.base_lin_vel[..., :2] ** 2, axis=-1) * s.dt
    return r, {"still": r}


def nan_reward(s):
    r = jnp.log(-jnp.abs(s.base_height) - 1.0)
    return r, {"broken": r}


# plain: adaptive lr, dataset collection. tuned: warm start, value warm-up, kl anchor, linear lr,
# action clip, and a candidate whose reward is NaN (the guard freezes it).
SETUPS = {
    "plain": (
        dict(dataset=ppo.DatasetConfig(collect=True, every=1, env_fraction=0.5)),
        [forward_reward, still_reward],
    ),
    "tuned": (
        dict(
            num_iterations=4,
            value_warmup_iters=1,
            anchor="kl",
            anchor_coef=0.5,
            lr_schedule="linear",
            action_clip=0.5,
        ),
        [forward_reward, nan_reward],
    ),
}


def _leaves(tree) -> dict:
    out = {}
    for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
        x = np.asarray(x)
        out[jax.tree_util.keystr(path)] = [float(x.astype(np.float64).sum()), float(x.reshape(-1)[0])]
    return out


def fingerprint() -> dict:
    env = toy.make_env()
    out = {}
    for name, (overrides, rewards) in SETUPS.items():
        cfg = ppo.PPOConfig.tiny(**overrides)
        trainer = ppo.make_train(cfg, env, rewards, toy)
        warm = None
        if name == "tuned":
            warm = ppo.make_policy(cfg.network, jax.random.PRNGKey(42), trainer.obs_size, trainer.action_size)
        state, metrics, data = trainer.train_chunk(trainer.init(jax.random.PRNGKey(7), warm_start=warm))
        out[name] = dict(
            state=_leaves(state),
            data=_leaves(data),
            metrics={k: np.asarray(v, np.float64).tolist() for k, v in sorted(metrics.items())},
        )
    return out


def dumps(fp: dict) -> str:
    """JSON with one line per leaf or metric (floats in repr, which reads back exactly)."""
    text = json.dumps(fp, indent=1, sort_keys=True)
    text = re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text)
    return re.sub(
        r"\[\s+((?:\[[^\[\]]*\],?\s*)+?)\s*\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text
    )


def entries() -> list[dict]:
    """The stored fingerprints, one per environment (numerics_env)."""
    with open(PATH) as f:
        return json.load(f)["fingerprints"]


if __name__ == "__main__":
    import numerics_env

    entry = dict(environment=numerics_env.environment(), numbers=fingerprint())
    moved = "--moved" in sys.argv[1:]  # the change means to move the numbers: keep only this entry
    text = dumps(dict(fingerprints=numerics_env.recorded(entries(), entry, moved=moved)))
    with open(PATH, "w") as f:
        f.write(text + "\n")
    print("recorded", entry["environment"], "in", PATH)
