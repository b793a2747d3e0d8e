"""VLM client against a scripted chat-completions server on 127.0.0.1 (no other address is contacted)."""

from __future__ import annotations

import base64
import glob
import json
import os
import socket

import cv2
import numpy as np
import pytest

try:
    from fake_vlm_server import FakeVLMServer, Reply, completion, error, slow
except ImportError:  # tests/ imported as a package
    from tests.fake_vlm_server import FakeVLMServer, Reply, completion, error, slow

from maroesl_jax.design.vlm_client import (
    ImagePart,
    Message,
    VLMAuthError,
    VLMBadResponse,
    VLMClient,
    VLMConfig,
    VLMConfigError,
    VLMConnectionError,
    VLMModelNotFound,
    VLMRateLimited,
    VLMReplayMiss,
    VLMRequestError,
    VLMServerError,
    VLMTimeout,
)

SECRET = "sk-test-SECRET-do-not-store-1234"


def _config(srv_url: str, **kw) -> VLMConfig:
    base = dict(
        base_url=srv_url,
        model="fake-vlm",
        api_key_env="MAROESL_TEST_KEY",
        n_samples=1,
        timeout_s=5.0,
        max_retries=2,
        backoff_s=0.01,
        backoff_max_s=0.05,
        image_size=64,
    )
    base.update(kw)
    return VLMConfig(**base)


def _client(cfg, run_dir, sleeps=None, key=SECRET):
    env = {"MAROESL_TEST_KEY": key} if key else {}
    return VLMClient(
        cfg, run_dir, sleep=(sleeps.append if sleeps is not None else (lambda s: None)), environ=env
    )


def _image(h=120, w=200):
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2, 2] = 255  # left half red (BGR, OpenCV order)
    return img


def _msgs(text="write a reward", image=None):
    content = (text,) if image is None else (text, ImagePart(image, "grid:"))
    return [Message.text("system", "you are a reward engineer"), Message("user", content)]


def _records(run_dir):
    files = sorted(glob.glob(os.path.join(run_dir, "vlm", "*-request.json")))
    out = []
    for f in files:
        resp = f.replace("-request.json", "-response.json")
        assert os.path.exists(resp), f"response record missing for {f}"
        with open(f) as a, open(resp) as b:
            out.append((json.load(a), json.load(b)))
    return out


def _all_text(run_dir):
    chunks = []
    for path in glob.glob(os.path.join(run_dir, "**", "*"), recursive=True):
        if os.path.isfile(path) and not path.endswith((".png", ".jpg")):
            with open(path, "rb") as f:
                chunks.append(f.read())
    return b"\n".join(chunks)


def test_good_reply_is_recorded_without_the_key(tmp_path):
    run = str(tmp_path / "run")
    with FakeVLMServer([completion("hello", prompt_tokens=1000, completion_tokens=500)]) as srv:
        cfg = _config(srv.base_url, price_per_1k_input=0.01, price_per_1k_output=0.03)
        client = _client(cfg, run)
        res = client.chat(_msgs(image=_image()), tag="designer")
        sent = srv.chat_requests[0]
    assert res.texts == ("hello",) and not res.replayed
    assert sent.headers["Authorization"] == f"Bearer {SECRET}"
    parts = sent.body["messages"][1]["content"]
    img_part = [p for p in parts if p["type"] == "image_url"][0]
    url = img_part["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert max(decoded.shape[:2]) == 64  # shrunk to image_size
    assert decoded[10, 5, 2] > 200 and decoded[10, 5, 0] < 50  # still red on the left: no channel swap
    # accounting
    assert client.usage.prompt_tokens == 1000 and client.usage.completion_tokens == 500
    assert client.usage.cost_usd == pytest.approx(0.01 + 0.015)
    assert client.usage.requests == 1
    with open(os.path.join(run, "vlm", "usage.json")) as f:
        assert json.load(f)["completion_tokens"] == 500
    # record: request with redacted key and image stored once as a file; response with the body
    [(req, resp)] = _records(run)
    assert req["headers"]["Authorization"] == "<redacted>"
    ref = [p for p in req["body"]["messages"][1]["content"] if p["type"] == "image_url"][0]["image_url"][
        "url"
    ]
    assert ref.startswith("file:images/") and os.path.exists(os.path.join(run, "vlm", ref[5:]))
    assert resp["body"]["choices"][0]["message"]["content"] == "hello"
    assert SECRET.encode() not in _all_text(run)


def test_jpeg_and_no_key_sends_no_authorization(tmp_path):
    with FakeVLMServer([completion("ok")]) as srv:
        client = _client(_config(srv.base_url, image_format="jpeg"), str(tmp_path), key=None)
        client.chat(_msgs(image=_image()))
        sent = srv.chat_requests[0]
    assert "Authorization" not in sent.headers
    url = [p for p in sent.body["messages"][1]["content"] if p["type"] == "image_url"][0]["image_url"]["url"]
    assert url.startswith("data:image/jpeg;base64,")


def test_429_then_success_honours_retry_after(tmp_path):
    sleeps: list[float] = []
    with FakeVLMServer(
        [error(429, "slow down", headers={"Retry-After": "0.04"}), completion("second time")]
    ) as srv:
        client = _client(_config(srv.base_url), str(tmp_path), sleeps)
        res = client.chat(_msgs())
        assert len(srv.chat_requests) == 2
    assert res.texts == ("second time",)
    assert sleeps == [pytest.approx(0.04)]  # Retry-After beats the 0.01 s backoff, under the 0.05 cap
    [(req, resp)] = _records(str(tmp_path))
    assert [a["status"] for a in resp["attempts"]] == [429, 200]
    assert client.usage.requests == 2


def test_429_forever_raises_rate_limited(tmp_path):
    with FakeVLMServer([error(429, "quota")] * 3) as srv:
        client = _client(_config(srv.base_url, max_retries=2), str(tmp_path))
        with pytest.raises(VLMRateLimited, match="429"):
            client.chat(_msgs())
        assert len(srv.chat_requests) == 3


def test_5xx_retried_then_server_error(tmp_path):
    with FakeVLMServer([error(503, "overloaded"), error(502, "bad gateway")]) as srv:
        client = _client(_config(srv.base_url, max_retries=1), str(tmp_path))
        with pytest.raises(VLMServerError, match="502"):
            client.chat(_msgs())
    [(req, resp)] = _records(str(tmp_path))
    assert resp["error"] == "VLMServerError" and len(resp["attempts"]) == 2


def test_401_fails_at_once_and_names_the_variable(tmp_path):
    with FakeVLMServer([error(401, "Incorrect API key provided")]) as srv:
        client = _client(_config(srv.base_url), str(tmp_path))
        with pytest.raises(VLMAuthError, match=r"MAROESL_TEST_KEY.*is set"):
            client.chat(_msgs())
        assert len(srv.chat_requests) == 1  # not retried
    [(req, resp)] = _records(str(tmp_path))
    assert resp["error"] == "VLMAuthError" and resp["attempts"][0]["status"] == 401
    assert SECRET.encode() not in _all_text(str(tmp_path))


def test_unknown_model(tmp_path):
    with FakeVLMServer([error(404, "The model `nope` does not exist", code="model_not_found")]) as srv:
        client = _client(_config(srv.base_url, model="nope"), str(tmp_path))
        with pytest.raises(VLMModelNotFound, match=r"'nope'.*/models"):
            client.chat(_msgs())
        assert len(srv.chat_requests) == 1


def test_slow_reply_times_out_after_retries(tmp_path):
    with FakeVLMServer([slow(1.0), slow(1.0)]) as srv:
        client = _client(_config(srv.base_url, timeout_s=0.2, max_retries=1), str(tmp_path))
        with pytest.raises(VLMTimeout, match="timeout_s=0.2"):
            client.chat(_msgs())
        assert len(srv.chat_requests) == 2
    [(req, resp)] = _records(str(tmp_path))
    assert resp["error"] == "VLMTimeout" and len(resp["attempts"]) == 2


def test_garbage_body_is_a_bad_response(tmp_path):
    with FakeVLMServer([Reply(200, "<html>not an API</html>")]) as srv:
        client = _client(_config(srv.base_url), str(tmp_path))
        with pytest.raises(VLMBadResponse, match="not JSON"):
            client.chat(_msgs())
    [(req, resp)] = _records(str(tmp_path))
    assert "<html>" in resp["attempts"][0]["body_text"]


def test_refused_connection(tmp_path, capsys):
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens there now
    sleeps = []
    client = _client(_config(f"http://127.0.0.1:{port}/v1", max_retries=1), str(tmp_path), sleeps=sleeps)
    with pytest.raises(VLMConnectionError, match="Is the server running"):
        client.chat(_msgs())
    # Each retry is said, with its delay, before the wait.
    err = capsys.readouterr().err
    assert (
        f"[vlm] attempt 1 of 2 failed (VLMConnectionError: could not reach http://127.0.0.1:{port}/v1" in err
    )
    assert f"retrying in {sleeps[0]:g} s" in err and "attempt 2 of 2" not in err
    from maroesl_jax.cli import main

    assert (
        main(
            [
                "vlm-check",
                "--base-url",
                f"http://127.0.0.1:{port}/v1",
                "--model",
                "m",
                "--retries",
                "0",
                "--run-dir",
                str(tmp_path / "check"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "no server replied" in err and "server's reply" not in err


def test_server_ignoring_n_is_topped_up(tmp_path):
    with FakeVLMServer([completion("a"), completion("b"), completion("c")]) as srv:
        client = _client(_config(srv.base_url), str(tmp_path))
        res = client.chat(_msgs(), n=3)
        assert [r.body["n"] for r in srv.chat_requests] == [3, 2, 1]
    assert res.texts == ("a", "b", "c") and len(res.seqs) == 3


def test_replay_is_free_and_identical(tmp_path):
    cache = str(tmp_path / "cache")
    msgs = _msgs(image=_image())
    script = [completion("one"), completion("two"), completion("three")]
    with FakeVLMServer(script) as srv:
        cfg = _config(srv.base_url, replay_dir=cache, supports_n=False)
        first = _client(cfg, str(tmp_path / "run1")).chat(msgs, n=2)
        second = _client(cfg, str(tmp_path / "run1")).chat(_msgs("another prompt"), n=1)
        assert len(srv.chat_requests) == 3
    # identical bodies twice (supports_n=False): occurrence numbers keep them apart
    with FakeVLMServer([]) as srv:
        cfg = _config(srv.base_url, replay_dir=cache, supports_n=False, cache_mode="replay")
        client = _client(cfg, str(tmp_path / "run2"), key=None)
        again = client.chat(msgs, n=2)
        assert again.texts == first.texts == ("one", "two") and again.replayed
        with pytest.raises(VLMReplayMiss, match="not in"):
            client.chat(_msgs("a prompt never sent"), n=1)
        assert srv.received == []  # zero HTTP requests
    assert client.usage.requests == 0 and client.usage.replayed == 2 and client.usage.cost_usd == 0
    assert second.texts == ("three",)
    recs = _records(str(tmp_path / "run2"))
    assert [r[1].get("replayed") for r in recs] == [True, True, False]


def test_sequence_numbers_continue_in_an_existing_run_dir(tmp_path):
    with FakeVLMServer([completion("a"), completion("b")]) as srv:
        cfg = _config(srv.base_url)
        _client(cfg, str(tmp_path)).chat(_msgs(), tag="designer")
        _client(cfg, str(tmp_path)).chat(_msgs(), tag="judge")
    names = sorted(os.path.basename(p) for p in glob.glob(str(tmp_path / "vlm" / "*-request.json")))
    assert names == ["00001-designer-request.json", "00002-judge-request.json"]


def test_config_errors_are_clear():
    with pytest.raises(VLMConfigError, match="base_url"):
        VLMConfig(base_url="localhost:8000")
    with pytest.raises(VLMConfigError, match="valid keys"):
        VLMConfig.from_dict({"base_url": "http://127.0.0.1:1/v1", "modle": "x"})
    with pytest.raises(VLMConfigError, match="variable"):
        VLMConfig(api_key_env="sk-abc-123 secret")
    with pytest.raises(VLMConfigError, match="replay_dir"):
        VLMConfig(cache_mode="replay")
    cfg = VLMConfig.from_dict(
        {"base_url": "http://127.0.0.1:1/v1", "model": "m", "extra_body": {"top_p": 0.5}}
    )
    assert VLMConfig.from_dict(cfg.to_dict()) == cfg


def test_vlm_check_command(tmp_path, capsys):
    from maroesl_jax.cli import main

    with FakeVLMServer([completion("Red."), error(401, "bad key")]) as srv:
        argv = [
            "vlm-check",
            "--base-url",
            srv.base_url,
            "--model",
            "fake-vlm",
            "--api-key-env",
            "MAROESL_UNSET_KEY",
            "--run-dir",
            str(tmp_path),
        ]
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert "VLM check OK" in out and "'Red.'" in out and "warning" not in out
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "VLMAuthError" in err and "MAROESL_UNSET_KEY" in err and "is NOT set" in err
        sent = srv.chat_requests[0].body
    urls = [p["image_url"]["url"] for p in sent["messages"][0]["content"] if p["type"] == "image_url"]
    assert len(urls) == 1
    # The check's test image must really be red, or its 'did it see the image' warning lies.
    img = cv2.imdecode(np.frombuffer(base64.b64decode(urls[0].split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    b, g, r = img[img.shape[0] // 2, img.shape[1] // 2]
    assert r > 200 and g < 60 and b < 60
    assert main(["vlm-check", "--base-url", "localhost:1234", "--run-dir", str(tmp_path)]) == 2


def test_oversized_request_error_says_what_to_shrink(tmp_path):
    with FakeVLMServer([error(400, "At most 4 image(s) may be provided in one request.")]) as srv:
        client = _client(_config(srv.base_url), str(tmp_path))
        with pytest.raises(VLMRequestError, match="lower image_size"):
            client.chat(_msgs(image=_image()))
        assert len(srv.chat_requests) == 1
