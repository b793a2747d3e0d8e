"""A scripted chat-completions server on loopback, for testing the VLM client, designer and judge.

It speaks just enough of the OpenAI protocol: POST /v1/chat/completions answers with the
next entry of its script, GET /v1/models lists one model. Each script entry is a `Reply`
(status, body, optional delay and headers). Every request it receives is kept (headers,
parsed JSON body) so a test can check what the client sent. It only ever binds 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Sequence


@dataclasses.dataclass
class Reply:
    status: int = 200
    body: Any = None  # dict/list -> JSON, str/bytes -> sent as-is
    delay_s: float = 0.0
    headers: dict[str, str] = dataclasses.field(default_factory=dict)


def completion(
    *texts: str, prompt_tokens: int = 100, completion_tokens: int = 50, model: str = "fake-vlm"
) -> Reply:
    """A 200 chat completion with one choice per text."""
    return Reply(
        200,
        {
            "id": "chatcmpl-fake",
            "object": "chat.completion",
            "model": model,
            "choices": [
                {"index": i, "message": {"role": "assistant", "content": t}, "finish_reason": "stop"}
                for i, t in enumerate(texts)
            ],
            "usage": {
                "prompt_tokens": prompt_tokens,
                "completion_tokens": completion_tokens,
                "total_tokens": prompt_tokens + completion_tokens,
            },
        },
    )


def error(status: int, message: str, headers: dict[str, str] | None = None, code: str | None = None) -> Reply:
    return Reply(
        status, {"error": {"message": message, "type": "fake_error", "code": code}}, headers=headers or {}
    )


def slow(delay_s: float, reply: Reply | None = None) -> Reply:
    r = dataclasses.replace(reply or completion("too late"))
    r.delay_s = delay_s
    return r


@dataclasses.dataclass
class Received:
    path: str
    headers: dict[str, str]
    body: Any


class FakeVLMServer:
    """`with FakeVLMServer([completion("hi")]) as srv: ... srv.base_url ... srv.received`"""

    def __init__(self, script: Sequence[Reply] = (), models: Sequence[str] = ("fake-vlm",)):
        self.script = list(script)
        self.models = list(models)
        self.received: list[Received] = []
        self._lock = threading.Lock()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        assert self._server is not None, "server not started"
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/v1"

    @property
    def chat_requests(self) -> list[Received]:
        return [r for r in self.received if r.path.endswith("/chat/completions")]

    def push(self, *replies: Reply) -> None:
        with self._lock:
            self.script.extend(replies)

    def _next(self) -> Reply:
        with self._lock:
            if not self.script:
                return error(500, "fake server: script exhausted (the test did not expect this request)")
            return self.script.pop(0)

    def __enter__(self) -> "FakeVLMServer":
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output clean
                pass

            def _send(self, reply: Reply):
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                body = reply.body
                if isinstance(body, (dict, list)):
                    data, ctype = json.dumps(body).encode(), "application/json"
                elif isinstance(body, str):
                    data, ctype = body.encode(), "text/plain"
                else:
                    data, ctype = (body or b""), "application/octet-stream"
                try:
                    self.send_response(reply.status)
                    self.send_header("Content-Type", ctype)
                    self.send_header("Content-Length", str(len(data)))
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def do_GET(self):
                outer.received.append(Received(self.path, dict(self.headers), None))
                if self.path.rstrip("/").endswith("/models"):
                    self._send(
                        Reply(
                            200,
                            {"object": "list", "data": [{"id": m, "object": "model"} for m in outer.models]},
                        )
                    )
                else:
                    self._send(error(404, f"no route {self.path}"))

            def do_POST(self):
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length)
                try:
                    body = json.loads(raw)
                except json.JSONDecodeError:
                    body = raw
                outer.received.append(Received(self.path, dict(self.headers), body))
                if not self.path.rstrip("/").endswith("/chat/completions"):
                    self._send(error(404, f"no route {self.path}"))
                    return
                self._send(outer._next())

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        assert self._server is not None
        self._server.shutdown()
        self._server.server_close()
