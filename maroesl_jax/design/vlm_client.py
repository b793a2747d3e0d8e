"""A small client for OpenAI-compatible chat completions with images (standard library only).

One protocol serves hosted models (OpenAI, and any provider with a compatible endpoint) and
local servers (vLLM, Ollama, LM Studio, llama.cpp): POST `{base_url}/chat/completions` with
a JSON body, images as base64 data URLs. Everything about the call lives in `VLMConfig`.

Behaviour that a long run depends on:
- The API key is read from the environment variable `api_key_env` at call time and never
  written anywhere; with the variable unset no Authorization header is sent (local servers).
- 429, 5xx, timeouts and refused connections are retried `max_retries` times with
  exponential backoff (a 429's Retry-After is honoured, capped at `backoff_max_s`).
- 401/403 and an unknown model fail at once with a message that says what to change.
- Every request and reply (or error) is saved under `<run_dir>/vlm/`; tokens and cost
  accumulate in `usage` and in `<run_dir>/vlm/usage.json`.
- With `replay_dir` set, replies are cached by request hash: a rerun with the same inputs
  makes no HTTP request and gets the same replies ("replay" mode enforces it).
"""

from __future__ import annotations

import base64
import dataclasses
import http.client
import ipaddress
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from typing import Any, Callable, Mapping, Sequence

import cv2
import numpy as np

from maroesl_jax.design.replay import ExchangeLog, ReplayCache, request_identity, request_key
from maroesl_jax.progress import say
from maroesl_jax.roles import ImageLike


# --------------------------------------------------------------------------- errors
class VLMError(RuntimeError):
    """Base class of everything the VLM client raises. `seq`: the exchange number in
    <run_dir>/vlm/ whose records tell the whole story (None before any request)."""

    seq: int | None = None


class VLMConfigError(VLMError):
    """The configuration cannot work (bad field, missing value)."""


class VLMAuthError(VLMError):
    """The server rejected the credentials (HTTP 401/403). Not retried."""


class VLMModelNotFound(VLMError):
    """The server does not know the model (or the base URL is wrong). Not retried."""


class VLMRequestError(VLMError):
    """Any other 4xx: the server refused the request as malformed. Not retried."""


class VLMTransientError(VLMError):
    """Retried errors that persisted past max_retries."""


class VLMRateLimited(VLMTransientError):
    """HTTP 429 on every attempt."""


class VLMServerError(VLMTransientError):
    """HTTP 5xx on every attempt."""


class VLMTimeout(VLMTransientError):
    """No reply within timeout_s on every attempt."""


class VLMConnectionError(VLMTransientError):
    """The server could not be reached on every attempt."""


class VLMBadResponse(VLMError):
    """HTTP 200, but the body is not a chat completion."""


class VLMReplayMiss(VLMError):
    """cache_mode='replay' and this request was never recorded."""


# --------------------------------------------------------------------------- config
@dataclasses.dataclass(frozen=True)
class VLMConfig:
    """How to reach the VLM and what to ask it for.

    base_url: the API root that has /chat/completions, e.g. "https://api.openai.com/v1",
      "http://localhost:8000/v1" (vLLM), "http://localhost:11434/v1" (Ollama),
      "http://localhost:1234/v1" (LM Studio).
    model: model name as the server knows it (GET {base_url}/models lists them).
    api_key_env: name of the environment variable holding the key (never the key itself).
    temperature / n_samples: sampling; n_samples is the default number of replies per ask.
    supports_n: False for servers that ignore `n` (the client then asks n times).
    timeout_s: limit on connecting and on each wait for data from the server.
    max_retries / backoff_s / backoff_max_s: retries of 429, 5xx, timeouts, refused
      connections; the wait doubles from backoff_s up to backoff_max_s.
    image_size: longest image side in pixels (larger images are shrunk, never enlarged).
    image_format: "png" or "jpeg" (jpeg_quality applies); image_detail: OpenAI's detail hint.
    max_tokens: reply length limit (None leaves it to the server).
    price_per_1k_input / price_per_1k_output: USD per 1000 tokens, for cost accounting.
    replay_dir: folder of the replay cache (None: no cache).
    cache_mode: "readwrite" (use and fill the cache), "replay" (use only; a miss is an
      error, no HTTP at all), "off".
    extra_body: extra JSON fields sent as-is (e.g. {"top_p": 0.9} or server-specific keys).
    """

    base_url: str = "https://api.openai.com/v1"
    model: str = "gpt-4o"
    api_key_env: str = "OPENAI_API_KEY"
    temperature: float = 0.8
    n_samples: int = 4
    supports_n: bool = True
    timeout_s: float = 120.0
    max_retries: int = 4
    backoff_s: float = 2.0
    backoff_max_s: float = 60.0
    image_size: int = 1024
    image_format: str = "png"
    jpeg_quality: int = 90
    image_detail: str = "high"
    max_tokens: int | None = 4096
    price_per_1k_input: float = 0.0
    price_per_1k_output: float = 0.0
    replay_dir: str | None = None
    cache_mode: str = "readwrite"
    extra_body: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        parsed = urllib.parse.urlparse(self.base_url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise VLMConfigError(
                f"VLMConfig.base_url must be an http(s) URL such as "
                f"'http://localhost:8000/v1', got {self.base_url!r}"
            )
        if not self.model:
            raise VLMConfigError(
                "VLMConfig.model is empty; set it to a model the server serves "
                f"(GET {self.base_url.rstrip('/')}/models lists them)"
            )
        if self.api_key_env and not self.api_key_env.replace("_", "").isalnum():
            raise VLMConfigError(
                "VLMConfig.api_key_env must be an environment variable *name* such as "
                "'OPENAI_API_KEY', got something else (never put the key itself in config)"
            )
        checks = [
            (0.0 <= self.temperature <= 2.0, f"temperature must be in [0, 2], got {self.temperature}"),
            (self.n_samples >= 1, f"n_samples must be >= 1, got {self.n_samples}"),
            (self.timeout_s > 0, f"timeout_s must be > 0, got {self.timeout_s}"),
            (self.max_retries >= 0, f"max_retries must be >= 0, got {self.max_retries}"),
            (self.backoff_s >= 0 and self.backoff_max_s >= 0, "backoff_s and backoff_max_s must be >= 0"),
            (self.image_size >= 64, f"image_size must be >= 64 px, got {self.image_size}"),
            (
                self.image_format in ("png", "jpeg", "jpg"),
                f"image_format must be 'png' or 'jpeg', got {self.image_format!r}",
            ),
            (1 <= self.jpeg_quality <= 100, f"jpeg_quality must be in [1, 100], got {self.jpeg_quality}"),
            (
                self.cache_mode in ReplayCache.MODES,
                f"cache_mode must be one of {ReplayCache.MODES}, got {self.cache_mode!r}",
            ),
            (self.cache_mode != "replay" or self.replay_dir, "cache_mode='replay' needs replay_dir"),
            (self.price_per_1k_input >= 0 and self.price_per_1k_output >= 0, "prices must be >= 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise VLMConfigError(f"VLMConfig: {msg}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "VLMConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise VLMConfigError(f"unknown VLM config key(s) {unknown}; valid keys: {sorted(names)}")
        return cls(**dict(d))

    def to_dict(self) -> dict:
        return {
            f.name: (dict(v) if isinstance(v := getattr(self, f.name), Mapping) else v)
            for f in dataclasses.fields(self)
        }

    @property
    def endpoint(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"


# --------------------------------------------------------------------------- messages
@dataclasses.dataclass(frozen=True)
class ImagePart:
    """An image inside a message: a file path or a BGR uint8 array [H, W, 3] (OpenCV order)."""

    image: ImageLike
    label: str = ""


@dataclasses.dataclass(frozen=True)
class Message:
    """A chat message; content items are text or images, in order."""

    role: str
    content: tuple[str | ImagePart, ...]

    @classmethod
    def text(cls, role: str, text: str) -> "Message":
        return cls(role, (text,))


@dataclasses.dataclass(frozen=True)
class Usage:
    requests: int = 0  # HTTP requests sent (retries included)
    replayed: int = 0  # replies served from the replay cache
    prompt_tokens: int = 0
    completion_tokens: int = 0
    replayed_prompt_tokens: int = 0
    replayed_completion_tokens: int = 0
    cost_usd: float = 0.0

    def __add__(self, other: "Usage") -> "Usage":
        return Usage(
            **{f.name: getattr(self, f.name) + getattr(other, f.name) for f in dataclasses.fields(self)}
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ChatResult:
    texts: tuple[str, ...]
    finish_reasons: tuple[str | None, ...]
    seqs: tuple[int, ...]  # exchange numbers in <run_dir>/vlm/
    usage: Usage
    replayed: bool


def load_image_bgr(image: ImageLike) -> np.ndarray:
    """A uint8 BGR image from a path or an array (BGR, as OpenCV and this project's grids and plots
    make them; gray and BGRA are accepted too), with a clear error otherwise."""
    if isinstance(image, (str, os.PathLike)):
        path = os.fspath(image)
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            raise VLMConfigError(f"cannot read image {path!r} (missing file or not an image)")
        return img
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating) and arr.size and float(np.nanmax(arr)) <= 1.0:
            arr = np.clip(arr * 255.0, 0, 255)
        arr = np.clip(np.nan_to_num(arr), 0, 255).astype(np.uint8)
    if arr.ndim == 2:
        return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR)
    if arr.ndim == 3 and arr.shape[2] == 3:
        return arr
    if arr.ndim == 3 and arr.shape[2] == 4:
        return cv2.cvtColor(arr, cv2.COLOR_BGRA2BGR)
    raise VLMConfigError(f"image array must be [H, W], [H, W, 3] (BGR) or [H, W, 4], got shape {arr.shape}")


def encode_image(image: ImageLike, size: int, fmt: str = "png", jpeg_quality: int = 90) -> tuple[bytes, str]:
    """(bytes, mime) with the longest side shrunk to `size` px."""
    img = load_image_bgr(image)
    h, w = img.shape[:2]
    scale = size / max(h, w)
    if scale < 1.0:
        img = cv2.resize(
            img, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA
        )
    if fmt in ("jpeg", "jpg"):
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        mime = "image/jpeg"
    else:
        ok, buf = cv2.imencode(".png", img)
        mime = "image/png"
    if not ok:
        raise VLMConfigError(f"could not encode an image of shape {img.shape} as {fmt}")
    return buf.tobytes(), mime


def _is_loopback(url: str) -> bool:
    host = urllib.parse.urlparse(url).hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _server_message(body: bytes) -> str:
    text = body.decode("utf-8", "replace").strip()
    try:
        obj = json.loads(text)
    except json.JSONDecodeError:
        return text[:500]
    err = obj.get("error", obj) if isinstance(obj, dict) else obj
    if isinstance(err, dict):
        return str(err.get("message") or err.get("detail") or err)[:500]
    return str(err)[:500]


def _looks_like_unknown_model(status: int, message: str) -> bool:
    m = message.lower()
    return status == 404 or (
        "model" in m
        and any(w in m for w in ("not found", "does not exist", "unknown", "not exist", "no such"))
    )


# --------------------------------------------------------------------------- client
class VLMClient:
    """Chat completions with images, retries, a run-directory record and a replay cache."""

    def __init__(
        self,
        config: VLMConfig,
        run_dir: str | os.PathLike,
        *,
        sleep: Callable[[float], None] = time.sleep,
        environ: Mapping[str, str] | None = None,
    ):
        self.config = config
        self.log = ExchangeLog(run_dir)
        self.cache = ReplayCache(config.replay_dir, config.cache_mode)
        self._sleep = sleep
        self._environ = os.environ if environ is None else environ
        self._usage = Usage()
        self._lock = threading.Lock()
        handlers = [urllib.request.ProxyHandler({})] if _is_loopback(config.base_url) else []
        # Local servers are reached directly even when http_proxy is set for the outside world.
        self._opener = urllib.request.build_opener(*handlers)

    @property
    def usage(self) -> Usage:
        return self._usage

    # ---- building the body
    def _content(self, content: Sequence[str | ImagePart]) -> list[dict] | str:
        parts: list[dict] = []
        for item in content:
            if isinstance(item, str):
                parts.append({"type": "text", "text": item})
            elif isinstance(item, ImagePart):
                if item.label:
                    parts.append({"type": "text", "text": item.label})
                raw, mime = encode_image(
                    item.image, self.config.image_size, self.config.image_format, self.config.jpeg_quality
                )
                url = f"data:{mime};base64,{base64.b64encode(raw).decode('ascii')}"
                parts.append(
                    {"type": "image_url", "image_url": {"url": url, "detail": self.config.image_detail}}
                )
            else:
                raise TypeError(f"message content must be str or ImagePart, got {type(item).__name__}")
        if all(p["type"] == "text" for p in parts):
            return "\n\n".join(p["text"] for p in parts)  # plain string: accepted by every server
        return parts

    def build_body(self, messages: Sequence[Message], n: int, temperature: float | None = None) -> dict:
        body: dict[str, Any] = {
            "model": self.config.model,
            "messages": [{"role": m.role, "content": self._content(m.content)} for m in messages],
            "temperature": self.config.temperature if temperature is None else float(temperature),
            "n": int(n),
        }
        if self.config.max_tokens is not None:
            body["max_tokens"] = int(self.config.max_tokens)
        body.update(dict(self.config.extra_body))
        return body

    # ---- public
    def chat(
        self,
        messages: Sequence[Message],
        *,
        n: int | None = None,
        tag: str = "chat",
        temperature: float | None = None,
    ) -> ChatResult:
        """Ask for n replies (default n_samples). Raises a VLMError subclass on failure."""
        want = self.config.n_samples if n is None else int(n)
        if want < 1:
            raise ValueError(f"n must be >= 1, got {want}")
        texts: list[str] = []
        finishes: list[str | None] = []
        seqs: list[int] = []
        usage = Usage()
        replayed = True
        # Servers that ignore `n` answer with one choice; ask again for the rest, but not forever.
        for _ in range(2 * want):
            if len(texts) >= want:
                break
            ask = (want - len(texts)) if self.config.supports_n else 1
            body = self.build_body(messages, ask, temperature)
            reply, seq, call_usage, was_replayed = self._exchange(body, tag)
            replayed = replayed and was_replayed
            usage = usage + call_usage
            seqs.append(seq)
            for choice in reply["choices"][: want - len(texts)]:
                texts.append(_choice_text(choice))
                finishes.append(choice.get("finish_reason"))
        if len(texts) < want:
            raise VLMBadResponse(
                f"asked for {want} replies but the server gave {len(texts)} over {len(seqs)} "
                "requests; set supports_n=False or lower n_samples"
            )
        return ChatResult(tuple(texts), tuple(finishes), tuple(seqs), usage, replayed)

    # ---- one exchange: cache, HTTP with retries, record
    def _headers(self) -> dict[str, str]:
        headers = {
            "Content-Type": "application/json",
            "Accept": "application/json",
            "User-Agent": "maroesl-jax-vlm/1",
        }
        key = self._environ.get(self.config.api_key_env, "") if self.config.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        return headers

    def _exchange(self, body: dict, tag: str) -> tuple[dict, int, Usage, bool]:
        cfg = self.config
        identity = request_identity(cfg.model, body)
        key = request_key(identity)
        occurrence = self.cache.claim(key)
        seq = self.log.next_seq()
        headers = self._headers()
        self.log.save_request(
            seq,
            tag,
            url=cfg.endpoint,
            headers=headers,
            body=body,
            key=key,
            meta={"occurrence": occurrence, "model": cfg.model},
        )
        cached = self._replayed(seq, tag, key, occurrence)
        if cached is not None:
            return cached
        # A placeholder first, so even a run killed mid-request leaves a response record.
        self.log.save_response(seq, tag, {"replayed": False, "attempts": [], "done": False, "pending": True})
        reply, error, attempts, http_requests = self._post_with_retries(
            json.dumps(body).encode("utf-8"), headers, seq, tag
        )
        if error is not None or reply is None:
            err = error or VLMBadResponse("no reply")
            self._add_usage(Usage(requests=http_requests))
            self.log.save_response(
                seq,
                tag,
                {
                    "replayed": False,
                    "attempts": attempts,
                    "done": False,
                    "error": type(err).__name__,
                    "message": str(err),
                },
            )
            err.seq = seq
            raise err
        usage = self._account(reply, replayed=False) + Usage(requests=http_requests)
        self._add_usage(Usage(requests=http_requests))
        self.cache.put(key, occurrence, reply, note={"model": cfg.model, "tag": tag})
        self.log.save_response(
            seq,
            tag,
            {
                "replayed": False,
                "attempts": attempts,
                "done": True,
                "status": 200,
                "body": reply,
                "usage": usage.to_dict(),
            },
        )
        return reply, seq, usage, False

    def _replayed(
        self, seq: int, tag: str, key: str, occurrence: int
    ) -> tuple[dict, int, Usage, bool] | None:
        """The cached reply as _exchange returns it (recorded as replayed), None when the server
        must be asked; raises VLMReplayMiss when it may not (cache_mode='replay')."""
        cached = self.cache.get(key, occurrence)
        if cached is not None:
            usage = self._account(cached, replayed=True)
            self.log.save_response(
                seq, tag, {"replayed": True, "status": 200, "body": cached, "usage": usage.to_dict()}
            )
            return cached, seq, usage, True
        if self.cache.mode == "replay":
            msg = (
                f"cache_mode='replay' but request {seq} ({tag}, key {key[:12]}, occurrence {occurrence}) "
                f"is not in {self.config.replay_dir}; the inputs differ from the recorded run. Rerun with "
                "cache_mode='readwrite' to call the server and record the reply."
            )
            self.log.save_response(seq, tag, {"replayed": False, "error": "VLMReplayMiss", "message": msg})
            miss = VLMReplayMiss(msg)
            miss.seq = seq
            raise miss
        return None

    def _post_with_retries(
        self, data: bytes, headers: dict[str, str], seq: int, tag: str
    ) -> tuple[dict | None, VLMError | None, list[dict], int]:
        """POST until a reply parses, a non-retryable error, or max_retries retries (backing off,
        at least Retry-After on HTTP 429); (reply, last error, attempt records, HTTP requests)."""
        cfg = self.config
        attempts: list[dict] = []
        http_requests = 0
        error: VLMError | None = None
        reply: dict | None = None
        for attempt in range(cfg.max_retries + 1):
            http_requests += 1
            reply, error, record, retry_after, final = self._attempt(attempt, data, headers)
            attempts.append(record)
            if final:
                break
            # Saved after every attempt, so an interrupted run still shows what happened.
            self.log.save_response(seq, tag, {"replayed": False, "attempts": attempts, "done": error is None})
            if error is None:
                break
            if attempt < cfg.max_retries:
                wait = min(cfg.backoff_max_s, cfg.backoff_s * (2**attempt))
                if retry_after is not None:
                    wait = min(cfg.backoff_max_s, max(wait, retry_after))
                attempts[-1]["retry_in_s"] = wait
                say(
                    f"[vlm] attempt {attempt + 1} of {cfg.max_retries + 1} failed ({type(error).__name__}: "
                    f"{str(error).split('; ')[0][:160]}); retrying in {wait:g} s"
                )
                self._sleep(wait)
        return reply, error, attempts, http_requests

    def _attempt(
        self, attempt: int, data: bytes, headers: dict[str, str]
    ) -> tuple[dict | None, VLMError | None, dict, float | None, bool]:
        """One POST: (parsed reply, error, attempt record, Retry-After s, final: an error no retry can fix)."""
        cfg = self.config
        t0 = time.monotonic()
        record: dict[str, Any] = {"attempt": attempt}
        retry_after: float | None = None
        reply: dict | None = None
        try:
            req = urllib.request.Request(cfg.endpoint, data=data, headers=headers, method="POST")
            with self._opener.open(req, timeout=cfg.timeout_s) as resp:
                raw = resp.read()
                record.update(status=resp.status, body_text=raw.decode("utf-8", "replace"))
            reply = _parse_completion(raw)
            record.pop("body_text")  # parsed fine: the response record keeps the parsed body
            error = None
        except urllib.error.HTTPError as e:
            raw = e.read() if e.fp is not None else b""
            message = _server_message(raw)
            record.update(status=e.code, body_text=raw.decode("utf-8", "replace"))
            error, retryable = self._http_error(e.code, message)
            if e.code == 429:
                retry_after = _retry_after(e.headers.get("Retry-After") if e.headers else None)
            if not retryable:
                record.update(error=type(error).__name__, message=str(error), elapsed_s=time.monotonic() - t0)
                return reply, error, record, retry_after, True
        except (socket.timeout, TimeoutError) as e:
            error = VLMTimeout(
                f"no reply from {cfg.endpoint} within timeout_s={cfg.timeout_s:g} s "
                f"({cfg.max_retries + 1} attempts); slow local models need a larger timeout_s"
            )
            record.update(exception=repr(e))
        except urllib.error.URLError as e:
            if isinstance(e.reason, (socket.timeout, TimeoutError)):
                error = VLMTimeout(
                    f"no reply from {cfg.endpoint} within timeout_s={cfg.timeout_s:g} s "
                    f"({cfg.max_retries + 1} attempts); slow local models need a larger timeout_s"
                )
            else:
                error = VLMConnectionError(
                    f"could not reach {cfg.endpoint}: {e.reason}. Is the server running "
                    "and is base_url right (it usually ends in /v1)?"
                )
            record.update(exception=repr(e))
        except (ConnectionError, OSError, http.client.HTTPException) as e:  # reset or cut off mid-reply
            error = VLMConnectionError(f"connection to {cfg.endpoint} failed: {e!r}")
            record.update(exception=repr(e))
        except VLMBadResponse as e:
            record.update(error="VLMBadResponse", message=str(e), elapsed_s=time.monotonic() - t0)
            return reply, e, record, retry_after, True
        record["elapsed_s"] = time.monotonic() - t0
        if error is not None:
            record.setdefault("error", type(error).__name__)
            record.setdefault("message", str(error))
        return reply, error, record, retry_after, False

    def _http_error(self, status: int, message: str) -> tuple[VLMError, bool]:
        cfg = self.config
        if status in (401, 403):
            key_state = "is set" if self._environ.get(cfg.api_key_env) else "is NOT set"
            return VLMAuthError(
                f"{cfg.base_url} rejected the request with HTTP {status} ({message}). The API key is read from "
                f"${cfg.api_key_env}, which {key_state}. Export a valid key in that variable, or set api_key_env "
                "to the variable that holds it; local servers (vLLM, Ollama) usually need none."
            ), False
        if status == 429:
            return VLMRateLimited(
                f"{cfg.base_url} kept answering HTTP 429 (rate limited: {message}) after "
                f"{cfg.max_retries + 1} attempts; lower n_samples or raise "
                "max_retries/backoff_s"
            ), True
        if status >= 500:
            return VLMServerError(
                f"{cfg.base_url} kept answering HTTP {status} ({message}) after "
                f"{cfg.max_retries + 1} attempts"
            ), True
        if _looks_like_unknown_model(status, message):
            return VLMModelNotFound(
                f"model {cfg.model!r} not found at {cfg.base_url} (HTTP {status}: {message}). Check the model "
                f"name (GET {cfg.base_url.rstrip('/')}/models lists what the server serves; for Ollama, "
                "`ollama pull <model>` first) and that base_url ends where /chat/completions lives "
                "(usually /v1)."
            ), False
        hint = ""
        if status == 413 or any(
            w in message.lower() for w in ("image", "context", "token", "too long", "too large")
        ):
            hint = (
                f"; the prompt may be too large for this server: lower image_size (now {cfg.image_size}), use "
                "image_format='jpeg', raise the server's context/image limits, or tile the judge's plots"
            )
        return VLMRequestError(
            f"{cfg.base_url} refused the request with HTTP {status}: {message}{hint}"
        ), False

    def _account(self, reply: Mapping[str, Any], replayed: bool) -> Usage:
        u = reply.get("usage") or {}
        pt = int(u.get("prompt_tokens") or 0)
        ct = int(u.get("completion_tokens") or 0)
        if replayed:
            usage = Usage(replayed=1, replayed_prompt_tokens=pt, replayed_completion_tokens=ct)
        else:
            cost = (
                pt / 1000.0 * self.config.price_per_1k_input + ct / 1000.0 * self.config.price_per_1k_output
            )
            usage = Usage(prompt_tokens=pt, completion_tokens=ct, cost_usd=cost)
        self._add_usage(usage)
        return usage

    def _add_usage(self, usage: Usage) -> None:
        with self._lock:
            self._usage = self._usage + usage
            snapshot = self._usage.to_dict()
        self.log.save_usage(snapshot)


def _choice_text(choice: Mapping[str, Any]) -> str:
    msg = choice.get("message") or {}
    content = msg.get("content")
    if content is None:
        content = choice.get("text", "")  # legacy completion-style servers
    if isinstance(content, list):  # some servers return content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    return str(content or "")


def _parse_completion(raw: bytes) -> dict:
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise VLMBadResponse(
            f"the server replied HTTP 200 with a body that is not JSON ({e}); first bytes: {raw[:200]!r}"
        ) from None
    if not isinstance(obj, dict) or not isinstance(obj.get("choices"), list) or not obj["choices"]:
        raise VLMBadResponse(
            f"the server replied HTTP 200 without 'choices'; is base_url an OpenAI-compatible "
            f"endpoint? Body starts: {str(obj)[:200]}"
        )
    return obj


def _retry_after(value: str | None) -> float | None:
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        return None
