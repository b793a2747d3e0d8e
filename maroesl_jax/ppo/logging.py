"""Progress lines and per-candidate JSONL metric files."""

from __future__ import annotations

import json
import math
import os
import sys
from typing import TextIO

import numpy as np

from maroesl_jax.fileio import atomic_write_text, read_jsonl
from maroesl_jax.progress import count, seconds


def _clean(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


class MetricsLog:
    """<run_dir>/metrics/candidate_<k>.jsonl: one JSON object per iteration and candidate.

    Each line: {"iteration", "env_steps" (this candidate's), "wall_s", <metric>: value, ...}.
    Episode metrics are null in iterations where no episode ended.
    """

    def __init__(self, run_dir: str, num_candidates: int):
        self.directory = os.path.join(run_dir, "metrics")
        os.makedirs(self.directory, exist_ok=True)
        self.paths = [os.path.join(self.directory, f"candidate_{k}.jsonl") for k in range(num_candidates)]

    def truncate_after(self, iteration: int) -> None:
        """Drop lines past `iteration` (written after the checkpoint a resumed run restarts from), and a
        line cut short by a kill mid-append (the next append would otherwise run on from its end)."""
        for path in self.paths:
            if os.path.exists(path):
                keep = [json.dumps(r) + "\n" for r in read_jsonl(path) if r.get("iteration", 0) <= iteration]
                atomic_write_text(path, "".join(keep))

    def write(
        self,
        metrics: dict[str, np.ndarray],
        first_iteration: int,
        steps_per_candidate_iter: int,
        wall_s: float,
    ) -> None:
        n_iters = next(iter(metrics.values())).shape[0]
        for k, path in enumerate(self.paths):
            with open(path, "a") as f:
                for i in range(n_iters):
                    it = first_iteration + i + 1
                    rec = {
                        "iteration": it,
                        "env_steps": it * steps_per_candidate_iter,
                        "wall_s": round(wall_s, 3),
                    }
                    no_episodes = float(metrics["episodes"][i, k]) == 0
                    for name, arr in metrics.items():
                        if no_episodes and (name.startswith("episode_") and name != "episodes"):
                            rec[name] = None
                        else:
                            rec[name] = _clean(arr[i, k])
                    f.write(json.dumps(rec) + "\n")


def read_metrics(run_dir: str, candidate: int = 0) -> list[dict]:
    """One candidate's metric lines; a line cut short by a kill is skipped. Raises if the file is missing."""
    path = os.path.join(run_dir, "metrics", f"candidate_{candidate}.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no metrics for candidate {candidate}: {path} does not exist")
    return read_jsonl(path)


class Progress:
    """One line per chunk: iteration, env steps, steps/s (all candidates), time left, returns and falls."""

    def __init__(self, total_iterations: int, enabled: bool = True, stream: TextIO | None = None):
        self.total = total_iterations
        self.enabled = enabled
        self.stream = stream or sys.stderr  # stdout stays for results (learn's last line is JSON)

    def update(
        self,
        iteration: int,
        env_steps: int,
        steps_per_s: float,
        metrics: dict[str, np.ndarray],
        note: str = "",
    ) -> str:
        last = {name: arr[-1] for name, arr in metrics.items()}
        rets = " ".join(f"{r:.3g}" for r in last["episode_return"])
        step_r = " ".join(f"{r:.3g}" for r in last["step_reward"])
        falls = " ".join(f"{int(f)}" for f in metrics["falls"].sum(axis=0))
        line = f"[ppo] it {iteration}/{self.total} | {count(env_steps)} steps | {count(steps_per_s)} steps/s"
        if (
            not note and 0 < iteration < self.total and steps_per_s > 0
        ):  # a compiling chunk says nothing of speed
            line += f" | ETA {seconds((self.total - iteration) * (env_steps / iteration) / steps_per_s)}"
        line += f" | ep_return {rets} | step_reward {step_r} | falls {falls}"
        if note:
            line += f" | {note}"
        if self.enabled:
            print(line, file=self.stream, flush=True)
        return line
