"""The `maroesl` command line. Each package contributes subcommands through a `commands` module
with `register(subparsers)`; a subcommand's handler returns the process exit code."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading
import traceback

# Modules that add subcommands; each defines register(subparsers).
COMMAND_MODULES = (
    "maroesl_jax.rewards.commands",
    "maroesl_jax.design.commands",
    "maroesl_jax.video.commands",
    "maroesl_jax.pipeline.commands",
    "maroesl_jax.evaluation.commands",
)


def build_parser() -> argparse.ArgumentParser:
    from maroesl_jax import __version__

    parser = argparse.ArgumentParser(
        prog="maroesl", description="Teach a Go2 a gait from one video (MA-ROESL in JAX)."
    )
    parser.add_argument("--version", action="version", version=f"maroesl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("interrupted; finished work is saved, rerun the same command to resume", file=sys.stderr)
        return 130


def console_main() -> None:
    """The `maroesl` command: main(), then exit. A run that stops early (a refused clip, an error,
    Ctrl-C) may leave a build thread inside XLA's compiler (pipeline/precompile.py), and Python's
    shutdown would then abort the process (rc -6, in place of the run's exit code and message) or
    wait for the compile. Everything the run keeps is written by then (atomic files, checkpoints
    saved to the end), so the process leaves at once instead, an uncaught error's traceback first."""
    code = 1
    try:
        code = main()
    finally:
        from maroesl_jax.compile_cache import BUILD_THREAD

        if any(t.name.startswith(BUILD_THREAD) and t.is_alive() for t in threading.enumerate()):
            if sys.exc_info()[0] is not None:
                traceback.print_exc()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console_main()
