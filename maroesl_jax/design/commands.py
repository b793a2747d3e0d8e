"""`maroesl vlm-check`: is the configured VLM reachable, does it take images, what does it cost.

One small request (a text question plus a generated test image), through the same client the
designer and judge use, so a wrong base URL, key or model name shows up here with the same
error message, in seconds, instead of in the middle of a run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time

import numpy as np


def _test_image() -> np.ndarray:
    """A 256x256 BGR image with one large red square on white: easy to describe, easy to check."""
    img = np.full((256, 256, 3), 255, np.uint8)
    img[64:192, 64:192] = (30, 30, 220)
    return img


def vlm_check(args: argparse.Namespace) -> int:
    from maroesl_jax.design.vlm_client import ImagePart, Message, VLMClient, VLMError
    from maroesl_jax.progress import waiting

    config = _check_config(args)
    if isinstance(config, int):  # the config could not be read: its exit code
        return config
    run_dir = args.run_dir or tempfile.mkdtemp(prefix="maroesl-vlm-check-")
    client = VLMClient(config, run_dir)
    image = args.image if args.image else _test_image()
    question = (
        "What is in this image? Answer in one short sentence."
        if args.image
        else "What colour is the square in this image? Answer with one word."
    )
    t0 = time.monotonic()
    try:
        with waiting(
            f"asking {config.model} at {config.base_url} (timeout {config.timeout_s:g} s, "
            f"up to {config.max_retries} retries)"
        ):
            result = client.chat([Message("user", (question, ImagePart(image)))], n=1, tag="vlm-check")
    except VLMError as e:
        return _report_check_failure(e, run_dir)
    _report_check_reply(config, client, result.texts[0].strip(), t0, bool(args.image), run_dir)
    return 0


def _check_config(args: argparse.Namespace):
    """The VLMConfig to check: the --config file's fields under the flags given; or 2, said on stderr,
    when the file or the fields are refused."""
    from maroesl_jax.design.vlm_client import VLMConfig, VLMError

    flags = {
        "base_url": args.base_url,
        "model": args.model,
        "api_key_env": args.api_key_env,
        "timeout_s": args.timeout,
        "max_retries": args.retries,
        "image_format": args.image_format,
        "image_size": args.image_size,
    }
    base = {}
    if args.config:
        try:
            with open(args.config, encoding="utf-8") as f:
                base = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            print(f"cannot read the VLM config {args.config!r}: {e}", file=sys.stderr)
            return 2
    # A check always asks the server (no replay cache) for one short, deterministic answer.
    fields = {
        **base,
        **{k: v for k, v in flags.items() if v is not None},
        "temperature": 0.0,
        "max_tokens": 200,
        "cache_mode": "off",
        "replay_dir": None,
    }
    try:
        return VLMConfig.from_dict(fields)
    except VLMError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2


def _report_check_failure(e: Exception, run_dir: str) -> int:
    """Says why the check failed and where its record is; 1."""
    from maroesl_jax.design.vlm_client import VLMConnectionError, VLMTimeout

    print(f"VLM check FAILED ({type(e).__name__}): {e}", file=sys.stderr)
    if isinstance(e, (VLMConnectionError, VLMTimeout)):
        print(
            f"no server replied; the request and each attempt are saved under {run_dir}/vlm/",
            file=sys.stderr,
        )
    else:
        print(f"the request and the server's reply are saved under {run_dir}/vlm/", file=sys.stderr)
    return 1


def _report_check_reply(config, client, reply: str, t0: float, own_image: bool, run_dir: str) -> None:
    """Prints the reply, its time since t0, the usage and the record; warns when the model did not name
    the test image's red square."""
    u = client.usage
    print(f"VLM check OK: {config.model} at {config.base_url}")
    print(f"  reply ({time.monotonic() - t0:.1f} s): {reply[:300]!r}")
    if not own_image and "red" not in reply.lower():
        print(
            "  warning: the model did not name the red square; it may not see images "
            "(is it a vision model, and does the server pass images through?)"
        )
    print(
        f"  tokens: {u.prompt_tokens} in, {u.completion_tokens} out; cost ${u.cost_usd:.4f}; "
        f"HTTP requests: {u.requests}"
    )
    print(f"  record: {run_dir}/vlm/")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "vlm-check",
        help="send one small image question to the configured VLM and report the result",
        description="Check a VLM endpoint (OpenAI-compatible chat completions: hosted, vLLM, Ollama, LM Studio) "
        "before a run: reachability, credentials, model name, image support, tokens and cost. "
        "Exits 0 when the model answered, 1 when the request failed, 2 for a bad configuration.",
    )
    p.add_argument("--config", help="JSON file with VLMConfig fields (see docs/vlm.md); flags override it")
    p.add_argument("--base-url", help="API root that has /chat/completions, e.g. http://localhost:11434/v1")
    p.add_argument("--model", help="model name as the server knows it")
    p.add_argument(
        "--api-key-env", help="name of the environment variable holding the API key (default OPENAI_API_KEY)"
    )
    p.add_argument("--image", help="ask about this image file instead of the built-in test image")
    p.add_argument("--image-format", choices=("png", "jpeg"), help="image encoding (default png)")
    p.add_argument("--image-size", type=int, help="longest image side in pixels")
    p.add_argument("--timeout", type=float, help="seconds to wait for the server (default 120)")
    p.add_argument("--retries", type=int, help="retries of 429/5xx/timeouts (default 4)")
    p.add_argument("--run-dir", help="where to save the request and reply (default: a new temp folder)")
    p.set_defaults(handler=vlm_check)
