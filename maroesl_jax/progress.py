"""Progress on stderr for every long wait (compile, train, evaluate, render, retry).

Stdout stays for results (learn's last line is JSON). When stderr is a terminal, a wait keeps one
live line (elapsed seconds, or a counter); when it is redirected to a log, every update is a plain
line, so the log holds no carriage returns.

    with progress.waiting("[ppo] compiling the PPO program (K=3, 2048 envs each)"):
        ...                                    # a line now, then the elapsed time, then 'done in 41 s'
    bar = progress.Bar("[iql] K=4", total=100_000, unit="step")
    bar.update(5_000, note="q 0.12")           # per chunk
    bar.close()
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

HEARTBEAT_S = 4.0
"""How often a wait written to a log says it is still going (a terminal's live line ticks every second)."""
QUIET_S = 3.0
"""Waits shorter than this end without a 'done' line."""


def stream() -> TextIO:
    return sys.stderr


def is_live(out: TextIO | None = None) -> bool:
    """A terminal (a live line can be redrawn), not a log file or pipe."""
    out = out or stream()
    try:
        return out.isatty()
    except (AttributeError, ValueError):
        return False


def say(msg: str) -> None:
    print(msg, file=stream(), flush=True)


def count(n: float, unit: str = "") -> str:
    """An amount with an adaptive unit: 37, 4.1k, 12.3k, 1.25M, 3.1G (never 0.00M for 37)."""
    n = float(n)
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= scale * 0.9995:  # 999,999 is 1.00M, not 1000k
            v = n / scale
            text = f"{v:.2f}" if abs(v) < 9.995 else f"{v:.1f}" if abs(v) < 99.95 else f"{v:.0f}"
            return f"{text}{suffix}{' ' + unit if unit else ''}"
    text = f"{n:.0f}" if n == int(n) or abs(n) >= 10 else f"{n:.2g}"
    return f"{text}{' ' + unit if unit else ''}"


def seconds(s: float) -> str:
    return f"{s:.0f} s" if s < 60 else f"{s / 60:.1f} min"


class waiting:
    """A wait of unknown length: says `what` at once, then (on a terminal) a live elapsed time or
    (in a log) a 'still ...' line every HEARTBEAT_S; 'done in ...' at the end when it took longer
    than QUIET_S. Use as a context manager, or call done() yourself."""

    def __init__(self, what: str, heartbeat_s: float = HEARTBEAT_S):
        self.what, self.heartbeat_s, self.out = what, heartbeat_s, stream()
        self.live = is_live(self.out)
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        print(f"{what}...", file=self.out, end="" if self.live else "\n", flush=True)
        self._thread = threading.Thread(target=self._tick, daemon=True)
        self._thread.start()

    def _tick(self) -> None:
        step = 1.0 if self.live else self.heartbeat_s
        while not self._stop.wait(step):
            elapsed = seconds(time.monotonic() - self.t0)
            if self.live:
                print(f"\r\033[K{self.what}... {elapsed}", file=self.out, end="", flush=True)
            else:
                print(f"{self.what}: still going, {elapsed}", file=self.out, flush=True)

    def done(self, failed: bool = False) -> float:
        """End the wait (failed: it ended by an exception); returns its seconds."""
        if self._stop.is_set():
            return time.monotonic() - self.t0
        self._stop.set()
        self._thread.join()
        elapsed = time.monotonic() - self.t0
        tail = f"stopped after {seconds(elapsed)}" if failed else f"done in {seconds(elapsed)}"
        if self.live:
            print(f"\r\033[K{self.what}... {tail}", file=self.out, flush=True)
        elif elapsed >= QUIET_S:
            print(f"{self.what}: {tail}", file=self.out, flush=True)
        return elapsed

    def __enter__(self) -> "waiting":
        return self

    def __exit__(self, exc_type, *_) -> None:
        self.done(failed=exc_type is not None)


class Bar:
    """Counted work (e.g. IQL gradient steps): one redrawn line on a terminal, a plain line per
    update in a log."""

    def __init__(self, label: str, total: int, start: int = 0, unit: str = "step"):
        self.label, self.total, self.n, self.unit = label, total, start, unit
        self.out, self.live = stream(), is_live()
        self.t0, self.start = time.monotonic(), start

    def update(self, n: int, note: str = "") -> str:
        self.n += n
        elapsed = time.monotonic() - self.t0
        rate = (self.n - self.start) / max(elapsed, 1e-9)
        line = (
            f"{self.label} {count(self.n)}/{count(self.total)} {self.unit}s | {count(rate)} {self.unit}s/s"
            + (f" | {note}" if note else "")
        )
        print(
            f"\r\033[K{line}" if self.live else line, file=self.out, end="" if self.live else "\n", flush=True
        )
        return line

    def close(self) -> None:
        if self.live:
            print(file=self.out, flush=True)
