"""How long reading a default-size phase-1 dataset back from disk takes on this machine.

    python benchmarks/dataset_read_cost.py [--rows 1843200] [--parts 10] [--dir /tmp/ds_read]

Up to session 8, `learn` read phase 1's dataset back from disk between stages (counted in no
stage); it now hands it to phase 2 in memory, and only a resumed run reads it (inside the first
IQL stage). This times that read for the default size (3 candidates x 256 env slots x 24 steps x
100 kept iterations = 1,843,200 rows in 10 parts, one per checkpoint), written as `learn` writes it.
Prints one JSON line: write time, first read and a second read (both from the page cache).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time

import jax
import numpy as np


def synthetic_part(rows: int, seed: int):
    """A dataset part with the field shapes `learn` writes (values are random; only size matters)."""
    from maroesl_jax.env import go2
    from maroesl_jax.env.reward_state import random_reward_state
    from maroesl_jax.ppo.dataset import Dataset

    rng = np.random.default_rng(seed)

    def floats(*shape):
        return rng.standard_normal((rows, *shape), dtype=np.float32)

    zeros = np.zeros(rows, np.float32)
    ints = np.zeros(rows, np.int32)
    return Dataset(
        obs=floats(go2.OBS_SIZE),
        privileged_obs=floats(go2.PRIVILEGED_OBS_SIZE),
        action=floats(go2.ACTION_SIZE),
        next_obs=floats(go2.OBS_SIZE),
        next_privileged_obs=floats(go2.PRIVILEGED_OBS_SIZE),
        reward=floats(),
        done=zeros,
        terminated=zeros,
        truncated=zeros,
        reward_state=jax.tree.map(np.asarray, random_reward_state(jax.random.PRNGKey(seed), rows)),
        candidate_id=ints,
        iteration=ints,
        source_id=ints,
    )


def main(argv=None) -> int:
    from maroesl_jax.ppo import load_run_dataset
    from maroesl_jax.ppo.dataset import save_dataset

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=1_843_200)
    ap.add_argument("--parts", type=int, default=10)
    ap.add_argument("--dir", default="/tmp/ds_read")
    args = ap.parse_args(argv)
    shutil.rmtree(args.dir, ignore_errors=True)
    per_part = args.rows // args.parts
    t0 = time.perf_counter()
    for i in range(args.parts):
        save_dataset(
            os.path.join(args.dir, "dataset", f"part_{50 * (i + 1):08d}.npz"), synthetic_part(per_part, i)
        )
    write_s = time.perf_counter() - t0
    size = sum(e.stat().st_size for e in os.scandir(os.path.join(args.dir, "dataset")))
    reads = []
    for _ in range(2):
        t0 = time.perf_counter()
        ds = load_run_dataset(args.dir)
        reads.append(time.perf_counter() - t0)
        assert len(ds) == per_part * args.parts
        del ds
    shutil.rmtree(args.dir, ignore_errors=True)
    print(
        json.dumps(
            dict(
                benchmark="dataset_read_cost",
                device=str(jax.devices()[0].device_kind),
                host_cpus=os.cpu_count(),
                rows=per_part * args.parts,
                parts=args.parts,
                bytes=size,
                bytes_per_row=size / (per_part * args.parts),
                write_s=round(write_s, 2),
                read_s=round(reads[0], 2),
                read_again_s=round(reads[1], 2),
            )
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
