"""PPO's numbers are pinned: two tiny toy chunks must give the stored fingerprint bit-for-bit
(CPU is deterministic on one machine and package set: the file holds one per environment, see
numerics_env). A change that is meant to move the numbers records them with `python
tests/ppo_fingerprint.py --moved` and says so in its commit; the same code on a machine whose
numbers differ records its own entry without `--moved`."""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import numerics_env  # noqa: E402
import ppo_fingerprint  # noqa: E402


def _differences(want, got, where=""):
    if isinstance(want, dict):
        out = [f"{where}/{k}: missing or extra" for k in sorted(set(want) ^ set(got))]
        for k in sorted(set(want) & set(got)):
            out += _differences(want[k], got[k], f"{where}/{k}")
        return out
    if not np.array_equal(np.asarray(want), np.asarray(got), equal_nan=True):
        return [f"{where}: stored {want}, now {got}"]
    return []


def test_ppo_numbers_match_the_stored_fingerprint():
    want, where = numerics_env.pick(ppo_fingerprint.entries(), numerics_env.environment())
    got = json.loads(ppo_fingerprint.dumps(ppo_fingerprint.fingerprint()))
    diff = _differences(want["numbers"], got)
    assert not diff, f"{len(diff)} numbers moved ({where}):\n" + "\n".join(diff[:20])
