"""Control steps/s of the full Go2 env step vs raw mjx.step of the same model, same process.

    python benchmarks/env_throughput.py --envs 1024 4096 8192 16384 32768
    python benchmarks/env_throughput.py --tiny      # CPU smoke run

Full step = PD loop at sim_dt + foot contacts/forces/kinematics + observations (with noise) +
RewardState + termination + auto-reset, with domain randomization on. Raw = the same number of
mjx.step substeps with a constant ctrl plus noise (no PD, no observations): the physics ceiling.
Prints one JSON line per env count.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from maroesl_jax.env import go2  # first: imports mujoco.mjx with its stdout notes sent to stderr
from mujoco import mjx  # noqa: E402,I001
from maroesl_jax.env.params import EnvParams


def _time(fn, state, repeats):
    for _ in range(2):  # compile; the second call catches a retrace from weak-typed inputs
        state = fn(state)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(repeats):
        state = fn(state)
    jax.block_until_ready(state)
    return time.perf_counter() - t0


def bench(n_envs: int, unroll: int, repeats: int, randomize: bool) -> dict:
    params = EnvParams()
    if not randomize:
        from maroesl_jax.env.params import no_randomization

        params = no_randomization(params)
    env = go2.make_env(params)
    keys = jax.random.split(jax.random.PRNGKey(0), n_envs)
    state = jax.jit(jax.vmap(lambda k: go2.reset(env, k)))(keys)
    vstep = jax.vmap(lambda s, a: go2.step(env, s, a))

    @jax.jit
    def full(carry):
        s, key = carry

        def body(c, _):
            s, key = c
            key, k = jax.random.split(key)
            a = 0.3 * jax.random.normal(k, (n_envs, 12))
            return (vstep(s, a), key), None

        return jax.lax.scan(body, (s, key), None, length=unroll)[0]

    data = jax.vmap(lambda _: env.init_data)(jnp.arange(n_envs))
    n_sub = params.n_substeps
    vmjx = jax.vmap(lambda d: mjx.step(env.model, d))

    @jax.jit
    def raw(carry):
        d, key = carry

        def body(c, _):
            d, key = c
            key, k = jax.random.split(key)
            ctrl = 0.5 * jax.random.normal(k, (n_envs, 12))
            d = d.replace(ctrl=ctrl)
            d = jax.lax.fori_loop(0, n_sub, lambda i, x: vmjx(x), d)
            return (d, key), None

        return jax.lax.scan(body, (d, key), None, length=unroll)[0]

    t_full = _time(full, (state, jax.random.PRNGKey(1)), repeats)
    t_raw = _time(raw, (data, jax.random.PRNGKey(2)), repeats)
    steps = n_envs * unroll * repeats
    return dict(
        bench="env_throughput",
        device=str(jax.devices()[0].device_kind),
        n_envs=n_envs,
        substeps=n_sub,
        sim_dt=params.sim_dt,
        randomization=randomize,
        full_steps_per_s=steps / t_full,
        raw_steps_per_s=steps / t_raw,
        ratio_full_to_raw=t_raw / t_full,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, nargs="+", default=[1024, 4096, 8192, 16384, 32768])
    ap.add_argument("--unroll", type=int, default=50, help="control steps per jitted call")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--no-randomization", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke: 8 envs, short unroll")
    args = ap.parse_args()
    if args.tiny:
        args.envs, args.unroll, args.repeats = [8], 5, 1
    for n in args.envs:
        print(json.dumps(bench(n, args.unroll, args.repeats, not args.no_randomization)), flush=True)


if __name__ == "__main__":
    main()
