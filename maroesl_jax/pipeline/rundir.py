"""The run directory is the record of a run, and what makes it resumable.

Every write is atomic (temp file + os.replace), so a file that exists is complete. A stage
is finished when its marker `stages/<name>.json` exists; the marker holds the stage's
summary and wall time. Rerunning skips finished stages and reads their outputs back.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any, Callable

from maroesl_jax import fileio
from maroesl_jax.compile_clock import compile_clock


class RunDirError(RuntimeError):
    pass


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """fileio.atomic_write_bytes, with a RunDirError that names the file and, for a full disk, the way on."""
    try:
        fileio.atomic_write_bytes(path, data)
    except OSError as e:
        hint = " (the disk is full: free space and rerun the same command to resume)" if e.errno == 28 else ""
        raise RunDirError(f"could not write {path}: {e}{hint}") from e
    return Path(path)


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(fileio.jsonable(obj), indent=2) + "\n")


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


class RunDir:
    """Paths and atomic, resumable I/O under one run directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "stages").mkdir(exist_ok=True)
        self._stage: str | None = None  # the stage run_stage is running: `saved` lines name it

    def path(self, *parts: str) -> Path:
        p = self.root.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    # ---- JSON / text
    def write_json(self, rel: str, obj: Any) -> Path:
        return atomic_write_json(self.path(rel), obj)

    def read_json(self, rel: str, default: Any = None) -> Any:
        p = self.root / rel
        if not p.exists():
            return default
        return json.loads(p.read_text())

    def write_text(self, rel: str, text: str) -> Path:
        return atomic_write_text(self.path(rel), text)

    # ---- events
    def event(self, kind: str, **fields) -> None:
        """Append one line to events.jsonl (append of a single short line is atomic enough on POSIX)."""
        fileio.append_jsonl(
            self.path("events.jsonl"), {"t": time.time(), "event": kind, **fileio.jsonable(fields)}
        )

    def saved(self, what: str, **fields) -> None:
        """Log durable work of the running stage (a checkpoint, a stored evaluation). When the stage
        is killed and resumed, the killed attempt's time up to its last such line is counted."""
        self.event("saved", stage=self._stage, what=what, **fields)

    # ---- stages
    def stage_done(self, name: str) -> bool:
        return (self.root / "stages" / f"{name}.json").exists()

    def stage_result(self, name: str) -> dict | None:
        return self.read_json(f"stages/{name}.json")

    def run_stage(self, name: str, fn: Callable[[], dict], *, log: Callable[[str], None] = print) -> dict:
        """Run fn() unless the stage is already finished; record its summary and wall time.

        The recorded wall time is the finishing attempt's plus, for each killed attempt, its time up
        to its last `saved` line: the work a resume kept. A killed attempt's unsaved work is redone
        and counted once, in the attempt that redid it. `compile` holds the finishing attempt's
        JAX compile timings (compile_clock), so wall_s - compile.compile_s is its running time."""
        if self.stage_done(name):
            result = self.stage_result(name)
            log(f"[resume] {name}: already done ({result.get('wall_s', 0):.1f} s), skipping")
            return result
        self.event("stage_start", stage=name)
        t0 = time.perf_counter()
        self._stage = name
        try:
            with compile_clock() as clock:
                result = dict(fn() or {})
        finally:
            self._stage = None
        this_attempt = time.perf_counter() - t0
        result["compile"] = dict(clock.as_dict(), attempt_wall_s=this_attempt)
        earlier = self._kept_time_of_earlier_attempts(name)
        result["wall_s"] = this_attempt + earlier
        if earlier:
            result["wall_s_earlier_attempts"] = earlier
        result["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        result = json.loads(json.dumps(fileio.jsonable(result)))  # what a resumed run will read back
        self.write_json(f"stages/{name}.json", result)
        self.event("stage_done", stage=name, wall_s=result["wall_s"])
        return result

    def _kept_time_of_earlier_attempts(self, name: str) -> float:
        """Seconds from each earlier start of stage `name` to that attempt's last `saved` line."""
        total, start, last = 0.0, None, None
        for rec in fileio.read_jsonl(self.root / "events.jsonl"):
            if rec.get("stage") != name:
                continue
            if rec.get("event") == "stage_start":  # a new attempt; the last one is the current
                total += (last - start) if start is not None and last is not None else 0.0
                start, last = rec["t"], None
            elif rec.get("event") == "saved" and start is not None:
                last = rec["t"]
        return total

    def resumed_stages(self) -> list[str]:
        """Stages started more than once (a kill or a time limit in between); run_stage adds
        their earlier attempts' kept time to their wall time."""
        starts: dict[str, int] = {}
        for rec in fileio.read_jsonl(self.root / "events.jsonl"):
            if rec.get("event") == "stage_start":
                starts[rec.get("stage")] = starts.get(rec.get("stage"), 0) + 1
        return sorted(k for k, n in starts.items() if n > 1)

    def stage_profile(self) -> dict[str, dict]:
        """Per finished stage: wall_s, and its finishing attempt's compile timings."""
        out = {}
        for p in sorted((self.root / "stages").glob("*.json")):
            rec = json.loads(p.read_text())
            out[p.stem] = dict(rec.get("compile") or {}, wall_s=float(rec.get("wall_s", 0.0)))
        return out

    def stage_times(self) -> dict[str, float]:
        return {name: rec["wall_s"] for name, rec in self.stage_profile().items()}
