"""Atomic file writes: a file that exists is complete (temp file in the same folder, fsync,
os.replace). Shared by the run directory, the VLM logs, the replay cache, saved policies and
datasets. Append-only logs (JSONL) are the exception: `read_jsonl` skips a line cut by a kill."""

from __future__ import annotations

import contextlib
import os


def _write_via_temp(path: str | os.PathLike, suffix: str, write) -> str:
    """write(tmp) a temp file beside `path`, then os.replace it there; on failure the temp file is
    removed and the OSError re-raised."""
    path = os.fspath(path)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = f"{path}.tmp.{os.getpid()}{suffix}"
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> str:
    """Write `data` to `path` atomically (fsynced before the rename)."""

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    return _write_via_temp(path, "", write)


def atomic_write_text(path: str | os.PathLike, text: str) -> str:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_savez(path: str | os.PathLike, **arrays) -> str:
    """np.savez to `path` atomically (a temp .npz beside it: savez would append .npz to another suffix)."""
    import numpy as np

    return _write_via_temp(path, ".npz", lambda tmp: np.savez(tmp, **arrays))


def jsonable(x):
    """`x` as plain JSON types: numpy/jax scalars and arrays to Python, dataclasses to dicts, paths to
    strings, NaN/inf to null (json.dumps would write `NaN`, which strict JSON readers reject), and
    anything else to its repr (a record should not fail to save over one odd value)."""
    import dataclasses
    import math

    import numpy as np

    if x is None or isinstance(x, str):
        return x
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.ndarray) or (hasattr(x, "tolist") and hasattr(x, "shape")):  # numpy and jax arrays
        return jsonable(np.asarray(x).tolist())
    if dataclasses.is_dataclass(x) and not isinstance(x, type):  # field by field: asdict deep-copies
        return {f.name: jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return repr(x)


def atomic_write_json(path: str | os.PathLike, obj, sort_keys: bool = False) -> str:
    import json

    return atomic_write_text(path, json.dumps(jsonable(obj), indent=2, sort_keys=sort_keys) + "\n")


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The records of an append-only JSONL log; [] when it does not exist. A line that does not
    parse (cut short by a kill mid-append) is skipped."""
    import json

    if not os.path.exists(path):
        return []
    records = []
    with open(path) as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def append_jsonl(path: str | os.PathLike, record: dict) -> None:
    """Append one record to a JSONL log. After a line cut short by a kill it starts a new line,
    so only the cut record is lost, not the next one too."""
    import json

    with open(path, "a+b") as f:
        end = f.seek(0, os.SEEK_END)
        cut = False
        if end:
            f.seek(end - 1)
            cut = f.read(1) != b"\n"
        f.write((("\n" if cut else "") + json.dumps(record) + "\n").encode())


class OutDirError(ValueError):
    """An output directory that cannot be used (a file, or not writable): a bad argument, exit 2."""


def writable_dir(path: str | os.PathLike, flag: str = "--out") -> str:
    """Make directory `path` (parents included) and prove it writable with a probe file, or raise
    OutDirError with one sentence that names `flag`, the path and the reason."""
    import tempfile

    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise OutDirError(
            f"{flag} {path} is an existing file, not a directory; give a directory path "
            "(it is created when missing)"
        )
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise OutDirError(
            f"{flag} {path} cannot be written ({e.strerror or e}); give a directory you can write to"
        ) from None
    return path
