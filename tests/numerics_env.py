"""What CPU JAX's numbers depend on besides the code, for the tests that pin them bit for bit.

CPU JAX is deterministic on one machine and package set, not across them: XLA compiles for the
host, and another vector width changes the order of sums. Such a test's file holds an entry per
environment; the first, made before environments were named, stands for any without its own.
"""

from __future__ import annotations

from importlib.metadata import version
from pathlib import Path

PACKAGES = ("jax", "jaxlib", "flax", "optax", "numpy")


def environment() -> str:
    """The CPU's vendor and vector width, and the versions of the packages that compute."""
    flags, vendor = set(), "unknown"
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "vendor_id":
                vendor = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    width = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else "other"
    return f"{vendor} {width}; " + ", ".join(f"{p} {version(p)}" for p in PACKAGES)


def pick(entries: list[dict], env: str) -> tuple[dict, str]:
    """(this environment's entry, else the unnamed one; words for a failure message)."""
    own = [e for e in entries if e.get("environment") == env]
    if own:
        return own[0], f"fingerprint of {env!r}"
    unnamed = next(e for e in entries if "environment" not in e)
    return unnamed, f"fingerprint of an unnamed environment (this one: {env!r}; record its own to compare)"


def recorded(entries: list[dict], entry: dict) -> list[dict]:
    """entries with `entry` as its environment's (replacing an older one)."""
    return [e for e in entries if e.get("environment") != entry["environment"]] + [entry]
