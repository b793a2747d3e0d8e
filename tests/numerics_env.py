"""What CPU JAX's numbers depend on besides the code, for the tests that pin them bit for bit.

CPU JAX is deterministic on one machine and package set, not across them: XLA compiles for the
host, and another vector width changes the order of sums. Such a test's file holds an entry per
environment; the first stands for any environment without its own.
- Same code, a machine whose numbers differ: record its entry (`recorded`).
- A change meant to move the numbers: record with moved=True, which keeps only the new entry
  (every other environment's numbers are then unknown until recorded there).
"""

from __future__ import annotations

import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGES = ("jax", "jaxlib", "flax", "optax", "numpy", "mujoco", "mujoco-mjx", "opencv-python-headless")


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:  # e.g. a source tree on PYTHONPATH
        return "unknown"


def environment() -> str:
    """JAX's backend, the CPU's architecture, vendor and vector width, and the versions of the
    packages that compute."""
    import jax

    flags, vendor = set(), "unknown"
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "vendor_id":
                vendor = value.strip()
            elif key.strip() in ("flags", "Features"):
                flags = set(value.split())
                break
    width = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else "other"
    packages = ", ".join(f"{p} {_version(p)}" for p in PACKAGES)
    return f"{jax.default_backend()} {platform.machine()} {vendor} {width}; {packages}"


def pick(entries: list[dict], env: str) -> tuple[dict, str]:
    """(this environment's entry, else the first one; words for a failure message)."""
    if not entries:
        raise ValueError("the fingerprint file holds no entry: record one")
    own = [e for e in entries if e.get("environment") == env]
    if own:
        return own[0], f"fingerprint of {env!r}"
    first = entries[0].get("environment", "an environment recorded before they were named")
    return entries[0], (
        f"fingerprint of {first!r}, not of this one ({env!r}): if the code is unchanged, record this "
        "environment's numbers"
    )


def recorded(entries: list[dict], entry: dict, moved: bool = False) -> list[dict]:
    """entries with `entry` as its environment's (replacing an older one); only `entry` if the
    numbers moved on purpose."""
    if moved:
        return [entry]
    return [e for e in entries if e.get("environment") != entry["environment"]] + [entry]
