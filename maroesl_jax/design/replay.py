"""The run directory's record of VLM traffic, and the replay cache that makes reruns free.

`ExchangeLog` writes every request and every reply (or error) under `<run_dir>/vlm/` as
`NNNNN-<tag>-request.json` / `NNNNN-<tag>-response.json`, numbered in call order. Images
are stored once, by content hash, under `vlm/images/`, and the saved request points at them,
so the record is complete without repeating megabytes of base64. Secrets never reach disk:
the Authorization header is redacted before anything is written.

`ReplayCache` maps a hash of the request (model and body, images by content hash; never
the endpoint, the key or the timeout) to the reply that came back. Identical requests made
several times in one run (n separate samples from a server that ignores `n`) are told
apart by their occurrence number, so a replayed run gets the same replies in the same order.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import threading
import time
from typing import Any, Mapping

from maroesl_jax.roles import atomic_write_bytes, atomic_write_json

_SEQ_RE = re.compile(r"^(\d{5,})-")
_DATA_URL_RE = re.compile(r"^data:(image/[a-z]+);base64,(.*)$", re.S)
_SECRET_HEADERS = ("authorization", "api-key", "x-api-key")


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def sha256_hex(data: bytes | str) -> str:
    if isinstance(data, str):
        data = data.encode("utf-8")
    return hashlib.sha256(data).hexdigest()


def redact_headers(headers: Mapping[str, str]) -> dict[str, str]:
    return {k: ("<redacted>" if k.lower() in _SECRET_HEADERS else v) for k, v in headers.items()}


def map_image_urls(body: Any, fn) -> Any:
    """Copy of a chat body with every image data URL replaced by fn(mime, raw_bytes)."""
    if isinstance(body, dict):
        out = {}
        for k, v in body.items():
            if k == "url" and isinstance(v, str):
                m = _DATA_URL_RE.match(v)
                if m:
                    out[k] = fn(m.group(1), base64.b64decode(m.group(2)))
                    continue
            out[k] = map_image_urls(v, fn)
        return out
    if isinstance(body, list):
        return [map_image_urls(v, fn) for v in body]
    return body


def request_identity(model: str, body: Mapping[str, Any]) -> dict:
    """What a reply depends on: the model and the body, images by content hash.

    The base URL is left out on purpose: a recorded run replays unchanged when the server
    moves (another port, host or tunnel) as long as the model and the prompts are the same.
    """
    slim = map_image_urls(dict(body), lambda mime, raw: f"sha256:{sha256_hex(raw)}:{mime}")
    return {"model": model, "body": slim}


def request_key(identity: Mapping[str, Any]) -> str:
    return sha256_hex(canonical_json(identity))


class ExchangeLog:
    """Numbered request/response records under `<run_dir>/vlm/`; safe to resume into."""

    def __init__(self, run_dir: str | os.PathLike):
        self.dir = os.path.join(os.fspath(run_dir), "vlm")
        self.image_dir = os.path.join(self.dir, "images")
        os.makedirs(self.image_dir, exist_ok=True)
        self._lock = threading.Lock()
        self._next = 1

    def _highest_on_disk(self) -> int:
        return max(
            (int(m.group(1)) for name in os.listdir(self.dir) if (m := _SEQ_RE.match(name))), default=0
        )

    def next_seq(self) -> int:
        """The next free number; rescans the folder so several logs on one run dir never collide."""
        with self._lock:
            seq = max(self._next, self._highest_on_disk() + 1)
            self._next = seq + 1
            return seq

    def path(self, seq: int, tag: str, kind: str) -> str:
        safe_tag = re.sub(r"[^A-Za-z0-9_.-]+", "_", tag) or "chat"
        return os.path.join(self.dir, f"{seq:05d}-{safe_tag}-{kind}.json")

    def store_image(self, mime: str, raw: bytes) -> str:
        ext = {"image/png": "png", "image/jpeg": "jpg"}.get(mime, "bin")
        name = f"{sha256_hex(raw)[:20]}.{ext}"
        path = os.path.join(self.image_dir, name)
        if not os.path.exists(path):
            atomic_write_bytes(path, raw)
        return f"images/{name}"

    def save_request(
        self,
        seq: int,
        tag: str,
        *,
        url: str,
        headers: Mapping[str, str],
        body: Mapping[str, Any],
        key: str,
        meta: Mapping[str, Any] | None = None,
    ) -> str:
        slim = map_image_urls(dict(body), lambda mime, raw: f"file:{self.store_image(mime, raw)}")
        record = {
            "seq": seq,
            "tag": tag,
            "time": time.time(),
            "url": url,
            "headers": redact_headers(headers),
            "replay_key": key,
            "body": slim,
            **(meta or {}),
        }
        path = self.path(seq, tag, "request")
        atomic_write_json(path, record)
        return path

    def save_response(self, seq: int, tag: str, record: Mapping[str, Any]) -> str:
        path = self.path(seq, tag, "response")
        atomic_write_json(path, {"seq": seq, "tag": tag, "time": time.time(), **record})
        return path

    def save_usage(self, usage: Mapping[str, Any]) -> None:
        atomic_write_json(os.path.join(self.dir, "usage.json"), usage)


class ReplayCache:
    """Replies keyed by request hash and occurrence number, one JSON file each.

    mode "readwrite": serve recorded replies, record new ones. "replay": serve only; a miss
    is an error (guarantees zero HTTP requests). "off": neither.
    """

    MODES = ("readwrite", "replay", "off")

    def __init__(self, root: str | os.PathLike | None, mode: str = "readwrite"):
        if mode not in self.MODES:
            raise ValueError(f"cache_mode must be one of {self.MODES}, got {mode!r}")
        if mode == "replay" and root is None:
            raise ValueError("cache_mode='replay' needs a replay_dir holding a recorded run's cache")
        self.root = None if root is None or mode == "off" else os.fspath(root)
        self.mode = mode if self.root else "off"
        self._seen: dict[str, int] = {}
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.root is not None

    def claim(self, key: str) -> int:
        """The occurrence number of this request in this session (0 for the first)."""
        with self._lock:
            occ = self._seen.get(key, 0)
            self._seen[key] = occ + 1
            return occ

    def _path(self, key: str, occurrence: int) -> str:
        assert self.root is not None
        return os.path.join(self.root, key[:2], f"{key}-{occurrence}.json")

    def get(self, key: str, occurrence: int) -> dict | None:
        if not self.enabled:
            return None
        path = self._path(key, occurrence)
        if not os.path.exists(path):
            return None
        try:
            with open(path, encoding="utf-8") as f:
                entry = json.load(f)
        except (OSError, json.JSONDecodeError):
            return None  # a damaged entry is a miss; the live reply will overwrite it
        return entry.get("response")

    def put(
        self, key: str, occurrence: int, response: Mapping[str, Any], note: Mapping[str, Any] | None = None
    ) -> None:
        if self.mode != "readwrite":
            return
        atomic_write_json(
            self._path(key, occurrence),
            {
                "key": key,
                "occurrence": occurrence,
                "saved": time.time(),
                "note": dict(note or {}),
                "response": dict(response),
            },
        )
