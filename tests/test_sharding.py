"""Candidate sharding (maroesl_jax.sharding, the `devices` option of PPO and IQL).

The equality checks need several devices, and XLA fixes the CPU device count when jax is first
imported (conftest.py imports it for every test). So they run in a subprocess, this file run as a
script with XLA_FLAGS=--xla_force_host_platform_device_count=4: it trains a K=4 toy-env PPO
population and a K=4 IQL population with devices=None and devices=4 (and 2), and prints one JSON
line of the largest differences, checked here. The error checks run in-process on one device.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
FAKE_DEVICES = 4


# --- the subprocess (no jax import at module level: XLA_FLAGS must come first) -------------------


def _max_diff(a, b) -> dict:
    """Over two pytrees of the same structure: float leaves' largest |a - b| / max(1, |a|) (inf on
    a NaN mismatch) and integer/bool leaves' (PRNG keys, counters, ids) largest |a - b|."""
    import jax
    import numpy as np

    la, ta = jax.tree.flatten(jax.device_get(a))
    lb, tb = jax.tree.flatten(jax.device_get(b))
    if ta != tb:
        raise AssertionError(f"tree structures differ: {ta} vs {tb}")
    worst, worst_int = 0.0, 0
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            raise AssertionError(f"shapes differ: {x.shape} vs {y.shape}")
        if x.size == 0:
            continue
        if x.dtype.kind in "fc":
            x, y = x.astype(np.float64), y.astype(np.float64)
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                worst = float("inf")
            else:
                worst = max(worst, float(np.nanmax(np.abs(x - y) / np.maximum(1.0, np.abs(x)))))
        else:
            worst_int = max(worst_int, int(np.max(np.abs(x.astype(np.int64) - y.astype(np.int64)))))
    return dict(float=worst, int=worst_int)


def _per_device_candidates(tree) -> list[int]:
    """How many candidates each device holds, over all leaves (one value if they all agree)."""
    import jax

    counts = set()
    for x in jax.tree.leaves(tree):
        counts.add(tuple(sorted(s.data.shape[0] for s in x.addressable_shards)))
    return sorted(counts)


def _ppo_checks() -> dict:
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, HERE)
    import ppo_toy_env as toy

    from maroesl_jax import ppo

    def forward(s):
        r = s.base_lin_vel[..., 0] * s.dt
        return r, {"forward": r}

    def still(s):
        r = -jnp.sum(s.base_lin_vel[..., :2] ** 2, axis=-1) * s.dt
        return r, {"still": r}

    def backward(s):
        r = -s.base_lin_vel[..., 0] * s.dt
        return r, {"backward": r}

    rewards = [forward, still, backward, forward]
    env = toy.make_env()
    base = dict(
        num_envs=8,
        unroll_length=8,
        chunk_iters=2,
        num_iterations=4,
        checkpoint_every=2,
        dataset=ppo.DatasetConfig(collect=True, every=1, env_fraction=0.5),
    )
    key = jax.random.PRNGKey(3)

    def train(devices):
        trainer = ppo.make_train(ppo.PPOConfig.tiny(devices=devices, **base), env, rewards, toy)
        state = trainer.init(key)
        placed = _per_device_candidates(state)
        chunks = []
        for _ in range(2):
            state, metrics, data = trainer.train_chunk(state)
            chunks.append((metrics, data))
        return trainer, state, chunks, placed

    _, ref_state, ref_chunks, _ = train(None)
    out, sharded_trainers = {}, {}
    for n in (4, 2):
        trainer, state, chunks, placed = train(n)
        sharded_trainers[n] = trainer
        out[f"ppo_d{n}"] = dict(
            state=_max_diff(ref_state, state),
            metrics=_max_diff([c[0] for c in ref_chunks], [c[0] for c in chunks]),
            data=_max_diff([c[1] for c in ref_chunks], [c[1] for c in chunks]),
            init_per_device=placed,
            state_per_device=_per_device_candidates(state),
            data_spec=list(chunks[0][1].obs.sharding.spec),
            metrics_replicated=bool(chunks[0][0]["loss"].sharding.is_fully_replicated),
        )

    # The run loop with checkpoints: stop after the first chunk, resume (restored onto one device,
    # resharded by train_chunk), and compare with the uninterrupted single-device run.
    trainer = sharded_trainers[4]
    with tempfile.TemporaryDirectory() as tmp:
        ppo.run(trainer, key, run_dir=tmp, progress=False, on_chunk=lambda it, m, s: True)
        resumed = ppo.run(trainer, key, run_dir=tmp, progress=False)
    out["ppo_resume_d4"] = dict(state=_max_diff(ref_state, resumed.state), iterations=resumed.iterations)

    try:
        ppo.make_train(ppo.PPOConfig.tiny(devices=4, **base), env, rewards[:3], toy)
        out["ppo_uneven_error"] = ""
    except ValueError as e:
        out["ppo_uneven_error"] = str(e)
    return out


def _iql_checks() -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from maroesl_jax import iql

    n, k, obs, priv, act = 256, 4, 5, 7, 3
    r = np.random.default_rng(0)
    f = lambda *s: jnp.asarray(r.normal(size=s), jnp.float32)  # noqa: E731
    data = iql.DeviceData(
        obs=f(n, obs),
        privileged_obs=f(n, priv),
        action=f(n, act),
        next_privileged_obs=f(n, priv),
        mask=jnp.asarray(r.uniform(size=n) > 0.05, jnp.float32),
        rewards=f(k, n),
    )
    key = jax.random.PRNGKey(5)
    out = {}
    for shared in (True, False):
        results = {}
        for devices in (None, 4) if not shared else (None, 4, 1):
            cfg = iql.IQLConfig.tiny(num_steps=40, chunk_steps=20, shared_indices=shared, devices=devices)
            learner = iql.make_learner(cfg, obs, priv, act)
            results[devices] = iql.train(learner, data, key, progress=False)
        a, b = results[None], results[4]
        out[f"iql_shared{int(shared)}_d4"] = dict(
            states=_max_diff(a.states, b.states),
            history=_max_diff(a.history, b.history),
            per_device=_per_device_candidates(b.states),
            steps=b.steps,
        )
        if shared:  # a 1-device mesh: the same local batch as the plain program
            out["iql_shared1_d1"] = dict(
                states=_max_diff(a.states, results[1].states),
                history=_max_diff(a.history, results[1].history),
            )
    learner = iql.make_learner(iql.IQLConfig.tiny(devices=4), obs, priv, act)
    try:
        learner.init(jax.random.split(key, 3))
        out["iql_uneven_error"] = ""
    except ValueError as e:
        out["iql_uneven_error"] = str(e)
    return out


def _worker() -> None:
    import jax

    jax.config.update("jax_platforms", "cpu")
    assert jax.device_count() == FAKE_DEVICES, jax.devices()
    print(json.dumps(dict(devices=jax.device_count(), **_ppo_checks(), **_iql_checks())))


if __name__ == "__main__":
    _worker()
    sys.exit(0)


# --- the tests ---------------------------------------------------------------------------------

import pytest  # noqa: E402


@pytest.fixture(scope="module")
def sharded_results() -> dict:
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={FAKE_DEVICES}",
    )
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=os.path.dirname(HERE),
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = proc.stdout.strip().splitlines()[-1]
    print(line)  # the measured differences (pytest -s shows them)
    return json.loads(line)


# Each device runs the single-device program on its K / n candidates with the same keys, so keys,
# counters and ids match exactly; floats match to rounding: XLA picks its kernels for the local
# batch size (K / n instead of K), which reorders some sums (measured: <= 5e-6 after 4 PPO
# iterations, <= 5e-7 after 40 IQL steps). A 1-device mesh (same local batch) is bit-identical.
TOLERANCE = 1e-4


def _assert_same(diff: dict, what: str, tol: float = TOLERANCE) -> None:
    assert diff["int"] == 0 and diff["float"] <= tol, (what, diff)


def test_sharded_ppo_population_equals_single_device(sharded_results):
    r = sharded_results
    assert r["devices"] == FAKE_DEVICES
    for n, per_device in ((4, 1), (2, 2)):
        got = r[f"ppo_d{n}"]
        for part in ("state", "metrics", "data"):
            _assert_same(got[part], f"ppo devices={n} {part}")
        assert got["init_per_device"] == [[per_device] * n] and got["state_per_device"] == [
            [per_device] * n
        ], got
        assert got["data_spec"] == [None, "candidates"] and got["metrics_replicated"], got


def test_sharded_ppo_run_resumes_from_checkpoint(sharded_results):
    got = sharded_results["ppo_resume_d4"]
    assert got["iterations"] == 4, got
    _assert_same(got["state"], "ppo resumed devices=4 state")


def test_sharded_iql_population_equals_single_device(sharded_results):
    for shared in (1, 0):
        got = sharded_results[f"iql_shared{shared}_d4"]
        assert got["steps"] == 40 and got["per_device"] == [[1] * FAKE_DEVICES], got
        _assert_same(got["states"], f"iql shared={shared} states")
        _assert_same(got["history"], f"iql shared={shared} history")
    one = sharded_results["iql_shared1_d1"]
    _assert_same(one["states"], "iql devices=1 states", tol=0.0)
    _assert_same(one["history"], "iql devices=1 history", tol=0.0)


def test_uneven_split_is_a_clear_error(sharded_results):
    for name in ("ppo_uneven_error", "iql_uneven_error"):
        msg = sharded_results[name]
        assert "3 candidates do not split evenly over 4 devices" in msg and "devices in [1, 3]" in msg, msg


def test_device_option_errors_on_one_device():
    import jax

    from maroesl_jax import iql, ppo
    from maroesl_jax.sharding import candidate_mesh, shard_candidates, usable_devices

    assert candidate_mesh(None) is None
    assert [usable_devices(k, 4) for k in (1, 2, 3, 4, 6, 8, 7)] == [1, 2, 3, 4, 3, 4, 1]
    mesh = candidate_mesh(1, num_candidates=3)
    assert mesh.axis_names == ("candidates",) and mesh.devices.size == 1
    too_many = jax.device_count() + 1
    with pytest.raises(ValueError, match=f"devices={too_many} but only"):
        candidate_mesh(too_many)
    with pytest.raises(ValueError, match="at least 1 device"):
        candidate_mesh(0)
    with pytest.raises(TypeError, match="jax Device objects"):
        candidate_mesh(["gpu:0"])
    with pytest.raises(ValueError, match="PPOConfig.devices"):
        ppo.PPOConfig.tiny(devices=0)
    with pytest.raises(ValueError, match="IQLConfig.devices"):
        iql.IQLConfig.tiny(devices=1.5)
    # One device: a 1-device mesh still shards (trivially) and leaves values alone.
    tree = {"w": jax.numpy.arange(6.0).reshape(3, 2), "t": jax.numpy.asarray(1.0)}
    placed = shard_candidates(tree, mesh)
    assert placed["w"].sharding.spec == jax.sharding.PartitionSpec("candidates")
    assert placed["t"].sharding.is_fully_replicated
    assert shard_candidates(tree, None) is tree
