"""Spread a population of K candidates over several devices with JAX's own sharding.

    mesh = candidate_mesh(4, num_candidates=8)      # 1-D Mesh, axis "candidates"; None for devices=None
    state = shard_candidates(state, mesh)           # leading K axis split over the devices
    data = replicate(data, mesh)                    # shared inputs: a full copy on every device
    fn = map_candidates(chunk, mesh, in_specs, out_specs)   # run `chunk` per device on its K / n slice
    n = usable_devices(num_candidates=6, max_devices=4)     # 3: the most devices K splits over

The candidates of a population never talk to each other (every op of PPO and IQL is vmapped
over K), so each device runs the same vmapped program on its own K / n candidates with no
communication: `map_candidates` is jax.shard_map with that meaning. Per candidate the program
is the one a single device runs, so results equal the single-device run for the same seeds.

Devices are taken from `jax.devices()`, which under `jax.distributed.initialize()` lists the
devices of *all* processes: the same program then runs over several hosts.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

CANDIDATE_AXIS = "candidates"
Devices = int | Sequence[Any] | None


def resolve_devices(devices: Devices) -> list | None:
    """None -> None (one default device, no sharding); n -> the first n of jax.devices() (global
    under jax.distributed); a sequence of jax Devices -> that list."""
    if devices is None:
        return None
    available = jax.devices()
    if isinstance(devices, (bool, np.bool_)):
        raise TypeError(f"devices must be None, a device count or a list of jax devices, got {devices!r}")
    if isinstance(devices, (int, np.integer)):
        n = int(devices)
        if n < 1:
            raise ValueError(f"devices={n}: need at least 1 device (or None for the single-device program)")
        if n > len(available):
            raise ValueError(
                f"devices={n} but only {len(available)} {jax.default_backend()} device(s) are visible "
                f"({', '.join(str(d) for d in available[:8])}); use devices <= {len(available)}. "
                "On several hosts call jax.distributed.initialize() first so jax.devices() lists all."
            )
        chosen = list(available[:n])
    else:
        chosen = list(devices)
        if not chosen:
            raise ValueError("devices is an empty list; pass None, a count, or jax devices")
        bad = [d for d in chosen if not isinstance(d, jax.Device)]
        if bad:
            raise TypeError(
                f"devices must be jax Device objects (from jax.devices()), got {type(bad[0]).__name__}"
            )
        if len(set(chosen)) != len(chosen):
            raise ValueError("devices lists the same device twice")
    if jax.process_count() > 1:
        # Every process runs the same program; one without a device in the mesh could not take part.
        missing = sorted(set(range(jax.process_count())) - {d.process_index for d in chosen})
        if missing:
            raise ValueError(
                f"under jax.distributed every process must own a device of the mesh; processes "
                f"{missing} have none among the {len(chosen)} chosen. Use devices=jax.device_count() "
                f"({jax.device_count()})."
            )
    return chosen


def check_divisible(num_candidates: int, mesh: Mesh | None) -> None:
    """Raise a clear error unless K splits evenly over the mesh's devices."""
    if mesh is None:
        return
    n = mesh.devices.size
    if num_candidates % n:
        fits = [d for d in range(1, n + 1) if num_candidates % d == 0]
        raise ValueError(
            f"{num_candidates} candidates do not split evenly over {n} devices: K must be a multiple of "
            f"the device count. Use devices in {fits}, or K = {(num_candidates // n + 1) * n} candidates."
        )


def usable_devices(num_candidates: int, max_devices: int | None = None) -> int:
    """The largest device count <= max_devices (default: jax.device_count()) that K splits over
    evenly, e.g. for a pipeline whose K shrinks when a proposed reward fails to compile."""
    limit = jax.device_count() if max_devices is None else max_devices
    if num_candidates < 1 or limit < 1:
        raise ValueError(f"need num_candidates >= 1 and max_devices >= 1, got {num_candidates}, {limit}")
    return max(d for d in range(1, min(limit, num_candidates) + 1) if num_candidates % d == 0)


def candidate_mesh(devices: Devices, num_candidates: int | None = None) -> Mesh | None:
    """A 1-D Mesh over `devices` with axis CANDIDATE_AXIS; None when devices is None.

    num_candidates: when given, K must be a multiple of the device count (ValueError otherwise).
    """
    chosen = resolve_devices(devices)
    if chosen is None:
        return None
    mesh = Mesh(np.asarray(chosen, dtype=object), (CANDIDATE_AXIS,))
    if num_candidates is not None:
        check_divisible(num_candidates, mesh)
    return mesh


def candidate_spec(axis: int = 0) -> P:
    """PartitionSpec splitting array axis `axis` over the candidates."""
    return P(*([None] * axis), CANDIDATE_AXIS)


def candidate_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    return NamedSharding(mesh, candidate_spec(axis))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def _put(x: Any, sharding: NamedSharding) -> jax.Array:
    if isinstance(x, jax.Array) and x.sharding == sharding:
        return x
    if sharding.is_fully_addressable:
        return jax.device_put(x, sharding)
    # Several processes: each builds its own shards from its (identical) full host copy.
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def shard_candidates(tree: Any, mesh: Mesh | None, axis: int = 0) -> Any:
    """Put every leaf of `tree` on `mesh`, split along array axis `axis` (the candidate axis);
    leaves with fewer dimensions (scalars) are replicated. mesh None: tree unchanged.

    Arrays already placed this way are returned as they are (no copy).
    """
    if mesh is None:
        return tree
    n = mesh.devices.size
    split, full = candidate_sharding(mesh, axis), replicated(mesh)

    def put(path, x):
        shape = np.shape(x)
        if len(shape) <= axis:
            return _put(x, full)
        if shape[axis] % n:
            raise ValueError(
                f"leaf {jax.tree_util.keystr(path)} has {shape[axis]} entries on the candidate axis "
                f"{axis} (shape {shape}), not a multiple of the {n} devices"
            )
        return _put(x, split)

    return jax.tree_util.tree_map_with_path(put, tree)


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """A full copy of every leaf on every device of `mesh` (shared inputs: env model, dataset)."""
    if mesh is None:
        return tree
    full = replicated(mesh)
    return jax.tree.map(lambda x: _put(x, full), tree)


def map_candidates(fn: Callable, mesh: Mesh, in_specs: Any, out_specs: Any) -> Callable:
    """jax.shard_map of `fn` over the candidate mesh: each device calls fn on its slice.

    fn must be per-candidate (vmapped over the leading K axis, no reduction across candidates),
    so the local K / n slice behaves as a smaller population. Replication is not checked
    (check_vma=False): fn's scans start some carries as constants and fill them with per-device
    values, which the checker would reject although the program is correct.
    """
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
