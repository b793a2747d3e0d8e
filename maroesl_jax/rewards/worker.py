"""The process where untrusted reward code first runs (used by maroesl_jax/rewards/compiler.py).

`check_in_sandbox`: the first execution of a new source happens in a worker process with
RLIMIT_DATA (4 GiB), RLIMIT_CPU (per check), RLIMIT_FSIZE = 0 (it cannot write files) and a
wall-clock timeout, on the CPU backend. The static check (checker.py) bounds loops, but
Python-level arithmetic on names (`x = x * x` in a loop, big integer powers through variables)
cannot be bounded statically; the limits turn those into a clean rejection instead of a hung or
out-of-memory trainer. A fresh child per source would pay 3-5 s of `import jax` on a small CPU,
so one worker is started per process on first use and reused; a worker that times out or dies
is killed and replaced by the next check. Set MAROESL_SANDBOX_MEM_MB to change the memory limit.

Run as `python -m maroesl_jax.rewards.worker` it is that worker (JSON lines on stdin/stdout): it
runs dynamic_checks.validate_in_this_process on each source.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time

import jax.numpy as jnp

from maroesl_jax.rewards.checker import Problem, RewardCompileError, check_code

# --- the worker process ------------------------------------------------------------------------------

DEFAULT_TIMEOUT_S = 60.0  # wall clock for one check, first-time op compilation included
STARTUP_TIMEOUT_S = 180.0  # importing jax on a busy small CPU
CPU_SECONDS_PER_CHECK = 60
DEFAULT_MEMORY_MB = 4096


def _worker_env() -> dict[str, str]:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"  # never touch the trainer's GPU
    env["CUDA_VISIBLE_DEVICES"] = ""
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # it may not write files at all
    package_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH", "")) if p)
    return env


class SandboxWorker:
    """One long-lived child process that runs first executions of reward code under limits."""

    def __init__(self, memory_mb: int | None = None):
        self.memory_mb = int(memory_mb or os.environ.get("MAROESL_SANDBOX_MEM_MB", DEFAULT_MEMORY_MB))
        self.proc: subprocess.Popen | None = None
        self._buffer = b""
        self._lock = threading.Lock()

    def _start(self) -> None:
        cmd = [sys.executable, "-m", "maroesl_jax.rewards.worker", "--memory-mb", str(self.memory_mb)]
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=_worker_env(),
            close_fds=True,
        )
        self._buffer = b""
        ready = self._read_line(STARTUP_TIMEOUT_S)
        if ready is None or not json.loads(ready).get("ready"):
            self.kill()
            raise RuntimeError(
                "could not start the reward sandbox worker (python -m maroesl_jax.rewards.worker); "
                "check that maroesl_jax imports in a fresh interpreter, or compile trusted code "
                "with compile_reward(..., isolate=False)"
            )

    def start_soon(self) -> None:
        """Start the worker in a background thread, so that its `import jax` overlaps the caller's
        own work (learn: the video analysis and the env build); the first check waits for it. A
        start that fails is left to that check, which starts again and reports."""

        def start() -> None:
            with self._lock:
                if self.proc is None or self.proc.poll() is not None:
                    try:
                        self._start()
                    except RuntimeError:
                        pass

        threading.Thread(target=start, name="reward-sandbox-start", daemon=True).start()

    def _read_line(self, timeout_s: float) -> str | None:
        """One protocol line from the worker, or None on timeout or end of file."""
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                return None
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return None
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode("utf-8")

    def check(self, code: str, timeout_s: float | None = None) -> tuple[str, ...]:
        """Run every dynamic check on `code` in the worker; return the component names or raise
        RewardCompileError. A worker that times out or dies is killed; the next check restarts one."""
        timeout_s = DEFAULT_TIMEOUT_S if timeout_s is None else float(timeout_s)
        with self._lock:
            if self.proc is None or self.proc.poll() is not None:
                self._start()
            request = json.dumps({"code": code, "cpu_s": CPU_SECONDS_PER_CHECK}) + "\n"
            try:
                self.proc.stdin.write(request.encode("utf-8"))
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError):
                self.kill()
                raise RewardCompileError(
                    Problem("the sandbox worker was not running; try again"), cacheable=False
                ) from None
            line = self._read_line(timeout_s)
            if line is None:
                died = self.proc.poll() is not None
                code_ = self.proc.returncode
                self.kill()
                if died:
                    raise RewardCompileError(
                        Problem(
                            f"the sandbox process running the reward died ({_describe_exit(code_)})",
                            hint=f"the code probably allocates too much memory (limit {self.memory_mb} MB) or computes "
                            "too long; keep it a short vectorised jnp computation",
                        ),
                        cacheable=False,
                    )
                raise RewardCompileError(
                    Problem(
                        f"the reward did not finish within {timeout_s:.0f} s in the sandbox",
                        hint="remove unbounded computation: rewards must be short vectorised jnp expressions",
                    ),
                    cacheable=False,
                )
        reply = json.loads(line)
        if reply.get("ok"):
            return tuple(reply["components"])
        raise RewardCompileError.from_dict(reply["error"])

    def kill(self) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            for stream in (self.proc.stdin, self.proc.stdout):
                try:
                    stream.close()
                except OSError:
                    pass
        self.proc = None

    def close(self) -> None:
        """Ask the worker to exit (end of its input), then make sure it did."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                pass
        self.kill()


def _describe_exit(returncode: int | None) -> str:
    if returncode is not None and returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        meaning = {
            "SIGXCPU": "CPU time limit exceeded",
            "SIGKILL": "killed, probably out of memory",
            "SIGABRT": "aborted, probably out of memory",
            "SIGSEGV": "crashed",
        }.get(name, "")
        return f"{name}{': ' + meaning if meaning else ''}"
    return f"exit code {returncode}"


_DEFAULT_WORKER: SandboxWorker | None = None
_DEFAULT_LOCK = threading.Lock()


def default_worker() -> SandboxWorker:
    """The process-wide worker, created on first use and closed at interpreter exit."""
    global _DEFAULT_WORKER
    with _DEFAULT_LOCK:
        if _DEFAULT_WORKER is None:
            _DEFAULT_WORKER = SandboxWorker()
            atexit.register(_DEFAULT_WORKER.close)
        return _DEFAULT_WORKER


def check_in_sandbox(code: str, timeout_s: float | None = None) -> tuple[str, ...]:
    """All dynamic checks of statically checked `code`, run in the sandbox worker."""
    return default_worker().check(code, timeout_s)


# --- worker side ---------------------------------------------------------------------------------------


def _limit_cpu(seconds: int) -> None:
    """Let this process use at most `seconds` more CPU time (SIGXCPU ends it)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    soft = int(math.ceil(usage.ru_utime + usage.ru_stime)) + int(seconds)
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))


def _limit_memory_and_files(memory_mb: int) -> None:
    import resource

    # RLIMIT_DATA (private writable memory: heap, anonymous mmap), not RLIMIT_AS: on a GPU host
    # the CUDA plugin maps tens of GiB of address space that is never backed, and an address-space
    # limit then fails every check with bad_alloc.
    limit = memory_mb * 2**20
    _, hard = resource.getrlimit(resource.RLIMIT_DATA)
    resource.setrlimit(
        resource.RLIMIT_DATA, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard)
    )
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write then fails with an error instead of a kill
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))


def _serve(memory_mb: int) -> None:
    protocol = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # anything printed by libraries goes to stderr, not into the protocol
    from maroesl_jax.rewards import dynamic_checks  # imports jax

    jnp.zeros(1).block_until_ready()  # start the CPU backend before the memory limit
    _limit_memory_and_files(memory_mb)
    protocol.write(json.dumps({"ready": True}) + "\n")
    for line in sys.stdin:
        request = json.loads(line)
        _limit_cpu(request.get("cpu_s", CPU_SECONDS_PER_CHECK))
        try:
            names = dynamic_checks.validate_in_this_process(check_code(request["code"]))
            reply = {"ok": True, "components": list(names)}
        except RewardCompileError as e:
            reply = {"ok": False, "error": e.to_dict()}
        except MemoryError:
            err = RewardCompileError(
                Problem(
                    f"the reward ran out of memory in the sandbox (limit {memory_mb} MB)",
                    hint="do not build large arrays, lists or strings",
                )
            )
            reply = {"ok": False, "error": err.to_dict()}
        except Exception as e:  # noqa: BLE001 - report, keep serving
            err = RewardCompileError(
                Problem(f"{type(e).__name__} while checking the reward: {str(e)[:300]}"), cacheable=False
            )
            reply = {"ok": False, "error": err.to_dict()}
        protocol.write(json.dumps(reply) + "\n")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="maroesl reward sandbox worker (JSON lines on stdin/stdout)")
    parser.add_argument("--memory-mb", type=int, default=DEFAULT_MEMORY_MB)
    _serve(parser.parse_args().memory_mb)
