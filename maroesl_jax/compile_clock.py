"""How much of a stretch of work went to building programs: JAX's own compile timings.

JAX reports the time of every trace, lowering and backend compile (a persistent-cache load
counts as a backend compile) through `jax.monitoring`. `compile_clock()` listens for the length
of a `with` block, so a stage can say how much of its wall time was compiling and how much was
running (issue 23's profile).

    with compile_clock() as clock:
        train(...)
    clock.as_dict()  # {'trace_s': 3.1, 'lower_s': 1.2, 'backend_s': 41.0, 'compile_s': 45.3, ...}
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from typing import Iterator

_DURATIONS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "backend_s",
}
_COUNTS = {
    "/jax/compilation_cache/cache_hits": "cache_hits",
    "/jax/compilation_cache/cache_misses": "cache_misses",
}


@dataclasses.dataclass
class CompileClock:
    """Sums of JAX's compile timings; filled in by the listeners of `compile_clock`."""

    trace_s: float = 0.0
    lower_s: float = 0.0
    backend_s: float = 0.0
    n_compiles: int = 0  # backend compiles, persistent-cache loads included
    cache_hits: int = 0
    cache_misses: int = 0
    thread: int | None = dataclasses.field(default=None, repr=False)  # only this thread's compiles

    @property
    def compile_s(self) -> float:
        return self.trace_s + self.lower_s + self.backend_s

    def on_duration(self, event: str, seconds: float, **_) -> None:
        field = _DURATIONS.get(event)
        if field is None or not self._mine():
            return
        setattr(self, field, getattr(self, field) + float(seconds))
        if field == "backend_s":
            self.n_compiles += 1

    def on_event(self, event: str, **_) -> None:
        field = _COUNTS.get(event)
        if field is not None and self._mine():
            setattr(self, field, getattr(self, field) + 1)

    def _mine(self) -> bool:
        # JAX calls the listeners in the thread that compiles.
        return self.thread is None or threading.get_ident() == self.thread

    def as_dict(self) -> dict:
        out = dict(dataclasses.asdict(self), compile_s=self.compile_s)
        out.pop("thread")
        return out


class _Listeners:
    """One pair of jax.monitoring listeners for the process, handing each event to the clocks open
    in the thread that reports it. Registering a listener per clock would add and remove entries
    of JAX's listener lists while other threads (the background builds) walk them, and a removal
    then makes a walk skip the next listener: a clock would miss a compile."""

    def __init__(self):
        self.lock = threading.Lock()
        self.open: list[CompileClock] = []
        self.registered = False

    def add(self, clock: CompileClock) -> None:
        from jax import monitoring

        with self.lock:
            if not self.registered:
                monitoring.register_event_duration_secs_listener(self.on_duration)
                monitoring.register_event_listener(self.on_event)
                self.registered = True
            self.open = [*self.open, clock]  # a new list: walks under way keep theirs

    def remove(self, clock: CompileClock) -> None:
        with self.lock:
            self.open = [c for c in self.open if c is not clock]

    def on_duration(self, event: str, seconds: float, **kw) -> None:
        for clock in self.open:
            clock.on_duration(event, seconds, **kw)

    def on_event(self, event: str, **kw) -> None:
        for clock in self.open:
            clock.on_event(event, **kw)


_LISTENERS = _Listeners()  # process-wide, as jax.monitoring's own listener lists are


@contextlib.contextmanager
def compile_clock() -> Iterator[CompileClock]:
    """Time JAX's compiles for the length of the block, those of the calling thread only (a program
    compiled ahead in a background thread is not this block's work)."""
    clock = CompileClock(thread=threading.get_ident())
    _LISTENERS.add(clock)
    try:
        yield clock
    finally:
        _LISTENERS.remove(clock)
