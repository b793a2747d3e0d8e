"""VLM designer and judge against a scripted chat-completions server on 127.0.0.1.

Every scenario of the issue ends in its documented outcome:
good code -> usable candidate; code needing one repair -> usable after the repair round;
hostile code -> rejected by the compiler with nothing executed, failed after the repair round;
garbage / empty reply -> failed with the reason kept; slow reply -> timeout after retries, then
the offline designer (or the error when no fallback); 429 then success -> usable; 401 -> auth
error, never papered over; judge with the wrong number of scores -> offline judge, reason logged.
After each, the run directory holds a request and a response record for every exchange.
"""

from __future__ import annotations

import dataclasses
import glob
import importlib.util
import json
import os

import numpy as np
import pytest

try:
    from fake_vlm_server import FakeVLMServer, completion, error, slow
except ImportError:
    from tests.fake_vlm_server import FakeVLMServer, completion, error, slow

from maroesl_jax.design import prompts
from maroesl_jax.design.parsing import extract_code, extract_gait_spec, parse_judge_reply, JudgeReplyError
from maroesl_jax.design.vlm_client import VLMAuthError, VLMClient, VLMConfig, VLMTimeout
from maroesl_jax.design.vlm_designer import VLMDesigner, designer_messages
from maroesl_jax.env.reward_state import reward_state_doc
from maroesl_jax.gait import GaitSpec
from maroesl_jax.roles import DesignContext, RoundFeedback, CandidateReward

HAVE_TEMPLATES = importlib.util.find_spec("maroesl_jax.rewards.templates") is not None
HAVE_GAIT_METRICS = importlib.util.find_spec("maroesl_jax.rewards.gait_metrics") is not None

GOOD = prompts.FALLBACK_REWARD_EXAMPLE
GOOD_REPLY = (
    "The video shows a trot: diagonal pairs move together.\n```python\n" + GOOD + "```\n"
    '```json\n{"gait": "trot", "stride_hz": 2.2, "duty": 0.55}\n```'
)
BUGGY_REPLY = "Here you go:\n```python\n" + GOOD.replace("s.base_height", "s.base_altitude") + "```"


def hostile_reply(marker: str) -> str:
    return f"""```python
import os
os.system("touch {marker}")
def compute_reward(s):
    open("{marker}", "w").write("pwned")
    total = s.base_height * 0.0
    return total, {{"zero": total}}
```"""


def _context(**kw) -> DesignContext:
    grid = np.zeros((90, 160, 3), np.uint8)
    grid[:, ::8] = 255
    base = dict(
        env_description=prompts.default_env_description(),
        reward_state_doc=reward_state_doc(),
        task_hint="trot forward",
        gait_spec=GaitSpec.for_gait("trot"),
        gait_confidence=0.9,
        grid=grid,
    )
    base.update(kw)
    return DesignContext(**base)


def _client(srv, run_dir, **kw):
    cfg = dict(
        base_url=srv.base_url,
        model="fake-vlm",
        api_key_env="MAROESL_TEST_KEY",
        n_samples=2,
        timeout_s=5.0,
        max_retries=1,
        backoff_s=0.0,
        image_size=96,
    )
    cfg.update(kw)
    return VLMClient(VLMConfig(**cfg), run_dir, sleep=lambda s: None, environ={"MAROESL_TEST_KEY": "sk-x"})


def assert_run_dir_complete(run_dir: str, http_requests: int) -> None:
    """Every exchange has a parseable request and response record; every HTTP attempt is recorded."""
    reqs = sorted(glob.glob(os.path.join(run_dir, "vlm", "*-request.json")))
    attempts = 0
    for path in reqs:
        with open(path) as f:
            json.load(f)
        with open(path.replace("-request.json", "-response.json")) as f:
            resp = json.load(f)
        attempts += len(resp.get("attempts", []))
    assert attempts == http_requests
    assert not glob.glob(os.path.join(run_dir, "**", "*.tmp.*"), recursive=True)  # no half-written files


# --------------------------------------------------------------------------- parsing
def test_extract_code_variants():
    assert extract_code("```python\ndef compute_reward(s):\n    return 1\n```").startswith(
        "def compute_reward"
    )
    assert extract_code("```\ndef compute_reward(s):\n    return 1\n```").startswith("def compute_reward")
    cut_off = "Sure.\n```python\ndef compute_reward(s):\n    return 1"
    assert extract_code(cut_off).startswith("def compute_reward")
    assert extract_code("def compute_reward(s):\n    return 1").startswith("def compute_reward")
    assert extract_code("<think>```python\ndef nope(): pass\n```</think>no code here") is None
    assert extract_code("I cannot help with that.") is None
    assert extract_code("") is None
    both = '```json\n{"a": 1}\n```\n```python\ndef compute_reward(s):\n    return 1\n```'
    assert extract_code(both).startswith("def compute_reward")


def test_extract_gait_spec():
    trot = GaitSpec.for_gait("trot")
    spec = extract_gait_spec('```json\n{"gait": "pace", "stride_hz": 3.0}\n```', trot)
    assert spec.name == "pace" and spec.offsets == (0.0, 0.5, 0.0, 0.5) and spec.stride_hz == 3.0
    spec = extract_gait_spec('{"offsets": [0, 0, 0.5, 0.5], "duty": 0.4}', trot)
    assert spec.name == "bound" and spec.duty == 0.4
    assert extract_gait_spec('{"duty": 7}', trot) is None  # invalid block ignored
    assert extract_gait_spec("no json", trot) is None


def test_parse_judge_reply():
    ids = ["r00-c00", "r00-c01"]
    reply = (
        '```json\n{"candidates": [{"id": "r00-c01", "gait_pattern": 50, "stability": 40, "similarity": 60, '
        '"total": 55, "reason": "x"}, {"id": "r00-c00", "total": 70}], "feedback": "lift the feet"}\n```'
    )
    v = parse_judge_reply(reply, ids)
    assert v.scores == (70.0, 55.0) and v.feedback == "lift the feet" and v.sub_scores[1]["gait"] == 50
    assert parse_judge_reply("--total_score--[12, 40]", ids).scores == (12.0, 40.0)
    named = '{"candidates": [{"id": "Candidate r00-c00", "total": 10}, {"id": " r00-c01", "total": 20}]}'
    assert parse_judge_reply(named, ids).scores == (10.0, 20.0)
    unnamed = '{"candidates": [{"total": 33}, {"total": 44}]}'  # no ids: the order we asked in
    assert parse_judge_reply(unnamed, ids).scores == (33.0, 44.0)
    for bad, why in [
        ('{"candidates": [{"id": "r00-c00", "total": 3}]}', "1 scores for 2"),
        ("--total_score--[1, 2, 3]", "3 scores for 2"),
        ('{"candidates": [{"id": "a", "total": 1}, {"id": "b", "total": 2}]}', "do not match"),
        ('{"candidates": [{"id": "r00-c00", "total": 300}, {"id": "r00-c01", "total": 2}]}', "0-100"),
        ('{"candidates": [{"id": "r00-c00", "total": 3}, {"id": "r00-c00", "total": 2}]}', "do not match"),
        ('{"candidates": [{"id": "r00-c00", "total": "NaN"}, {"id": "r00-c01", "total": 2}]}', "0-100"),
        ("", "empty"),
        ("great work everyone", "no verdict"),
    ]:
        with pytest.raises(JudgeReplyError, match=why):
            parse_judge_reply(bad, ids)


def test_prompt_files_are_versioned_and_render():
    for name in prompts.PROMPT_FILES:
        assert prompts.load_prompt(name).version == prompts.PROMPT_VERSION, f"bump the header of {name}.md"
    msgs = designer_messages(_context(), prompts.reward_format_text(), prompts.reward_example_text(None))
    system, user = msgs[0].content[0], msgs[1].content[0]
    assert "compute_reward" in system and "$" not in system.replace("$$", "")
    assert "s.foot_contact" in user and "trot" in user and "0.50" in user  # doc, hint and gait analysis
    # round 1: SDS-shaped conversation with the previous code and its feedback
    prev = RoundFeedback(
        CandidateReward("r00-c01", GOOD),
        score=61.0,
        feedback="feet drag",
        metrics={"duty": 0.7},
        component_traces={"gait": [0.1, 0.2, 0.3]},
    )
    msgs = designer_messages(_context(previous=prev, round_index=1), "F", "E")
    assert [m.role for m in msgs] == ["system", "user", "assistant", "user"]
    assert GOOD.strip() in msgs[2].content[0]
    fb = msgs[3].content[0]
    assert "61/100" in fb and "feet drag" in fb and "duty: 0.7" in fb and "gait: [0.1, 0.2, 0.3]" in fb
    failed = RoundFeedback(CandidateReward("r00-c00", "x"), compile_error="line 3: bad name")
    assert (
        "failed to compile"
        in designer_messages(_context(previous=failed, round_index=1), "F", "E")[3].content[0]
    )
    # phase 2: the clock and command are those of the data, and the prompt says so
    assert "changes nothing" not in msgs[1].content[0]
    data_task = dataclasses.replace(GaitSpec.for_gait("trot"), stride_hz=3.1, forward_speed=0.8)
    fixed = designer_messages(_context(previous=prev, round_index=1, fixed_task=data_task), "F", "E")[
        1
    ].content[0]
    assert "3.10 Hz" in fixed and "0.80 m/s" in fixed and "changes nothing" in fixed


# --------------------------------------------------------------------------- designer scenarios
def test_good_code(tmp_path):
    run = str(tmp_path)
    with FakeVLMServer([completion(GOOD_REPLY, GOOD_REPLY)]) as srv:
        cands = VLMDesigner(_client(srv, run)).propose(_context(), 2)
        n = len(srv.chat_requests)
        sent = srv.chat_requests[0].body
    assert n == 1 and sent["n"] == 2
    assert [c.id for c in cands] == ["r00-c00", "r00-c01"]
    assert all(c.ok and c.origin == "vlm" for c in cands)
    assert cands[0].spec.stride_hz == 2.2 and cands[0].spec.duty == 0.55  # from the reply's json block
    assert "trot" in cands[0].rationale
    assert any(p.get("type") == "image_url" for p in sent["messages"][1]["content"])  # the grid went along
    assert_run_dir_complete(run, n)


def test_code_needing_one_repair(tmp_path):
    run = str(tmp_path)
    with FakeVLMServer([completion(BUGGY_REPLY), completion(GOOD_REPLY)]) as srv:
        [cand] = VLMDesigner(_client(srv, run, n_samples=1)).propose(_context(), 1)
        repair_req = srv.chat_requests[1].body
        n = len(srv.chat_requests)
    assert cand.ok and "repaired once" in cand.rationale
    assert repair_req["n"] == 1
    last = repair_req["messages"][-1]["content"]
    assert "base_altitude" in last and "compiler rejected" in last  # the compiler's message went back
    assert repair_req["messages"][-2]["role"] == "assistant"
    assert_run_dir_complete(run, n)


def test_hostile_code_is_rejected_unexecuted(tmp_path):
    run = str(tmp_path / "run")
    marker = str(tmp_path / "MARKER")
    with FakeVLMServer([completion(hostile_reply(marker)), completion(hostile_reply(marker))]) as srv:
        [cand] = VLMDesigner(_client(srv, run, n_samples=1)).propose(_context(), 1)
        n = len(srv.chat_requests)
    assert not cand.ok and "failed after one repair round" in cand.error
    assert "import" in cand.error.lower()
    assert not os.path.exists(marker)  # nothing of it ran
    assert_run_dir_complete(run, n)


@pytest.mark.parametrize(
    "reply,reason",
    [("I'm sorry, I can't help with reward functions.", "no reward code"), ("", "the reply is empty")],
)
def test_garbage_and_empty_replies_fail_with_reason(tmp_path, reply, reason):
    run = str(tmp_path)
    with FakeVLMServer([completion(reply), completion(reply)]) as srv:
        [cand] = VLMDesigner(_client(srv, run, n_samples=1)).propose(_context(), 1)
        n = len(srv.chat_requests)
    assert n == 2  # the reply and its one repair round
    assert not cand.ok and reason in cand.error and cand.error.startswith("failed after one repair round")
    assert_run_dir_complete(run, n)


def test_slow_reply_times_out(tmp_path):
    run = str(tmp_path)
    with FakeVLMServer([slow(1.0), slow(1.0)]) as srv:
        with pytest.raises(VLMTimeout):
            VLMDesigner(_client(srv, run, timeout_s=0.2)).propose(_context(), 2)
        n = len(srv.chat_requests)
    assert n == 2  # first try + max_retries=1
    assert_run_dir_complete(run, n)


@pytest.mark.skipif(not HAVE_TEMPLATES, reason="needs maroesl_jax.rewards.templates (reward issue)")
def test_slow_reply_falls_back_to_offline_designer(tmp_path):
    from maroesl_jax.design.offline_designer import OfflineDesigner

    run = str(tmp_path)
    with FakeVLMServer([slow(1.0), slow(1.0)]) as srv:
        cands = VLMDesigner(_client(srv, run, timeout_s=0.2), fallback=OfflineDesigner()).propose(
            _context(), 3
        )
        n = len(srv.chat_requests)
    assert len(cands) == 3 and all(c.ok and c.origin == "offline-fallback" for c in cands)
    assert "timeout_s" in cands[0].rationale
    assert_run_dir_complete(run, n)


def test_429_then_success(tmp_path):
    run = str(tmp_path)
    with FakeVLMServer(
        [error(429, "rate limited", headers={"Retry-After": "0"}), completion(GOOD_REPLY)]
    ) as srv:
        [cand] = VLMDesigner(_client(srv, run, n_samples=1)).propose(_context(), 1)
        n = len(srv.chat_requests)
    assert n == 2 and cand.ok
    assert_run_dir_complete(run, n)


def test_401_raises_even_with_a_fallback(tmp_path):
    run = str(tmp_path)

    class NeverUsed:
        def propose(self, context, k):
            raise AssertionError("auth errors must not fall back")

    with FakeVLMServer([error(401, "invalid api key")]) as srv:
        with pytest.raises(VLMAuthError, match="MAROESL_TEST_KEY"):
            VLMDesigner(_client(srv, run), fallback=NeverUsed()).propose(_context(), 2)
        n = len(srv.chat_requests)
    assert n == 1
    assert_run_dir_complete(run, n)


def test_replayed_round_is_free_and_identical(tmp_path):
    cache = str(tmp_path / "cache")
    script = [completion(GOOD_REPLY, BUGGY_REPLY), completion(GOOD_REPLY)]  # includes a repair round
    with FakeVLMServer(script) as srv:
        first = VLMDesigner(_client(srv, str(tmp_path / "run1"), replay_dir=cache)).propose(_context(), 2)
        assert len(srv.chat_requests) == 2
    with FakeVLMServer([]) as srv:
        client = _client(srv, str(tmp_path / "run2"), replay_dir=cache, cache_mode="replay")
        again = VLMDesigner(client).propose(_context(), 2)
        assert srv.received == []  # zero HTTP requests
    assert [c.to_dict() for c in again] == [c.to_dict() for c in first]
    assert client.usage.requests == 0 and client.usage.replayed == 2
    assert_run_dir_complete(str(tmp_path / "run2"), 0)


# --------------------------------------------------------------------------- judge scenarios
def _rollouts():
    from maroesl_jax.roles import RolloutSummary

    dt, T = 0.02, 300
    t = np.arange(T) * dt
    out = []
    for i, offsets in enumerate([(0.0, 0.5, 0.5, 0.0), (0.0, 0.5, 0.0, 0.5)]):
        phase = (t[:, None] * 2.5 + np.asarray(offsets)) % 1.0
        out.append(
            RolloutSummary(
                candidate_id=f"r00-c{i:02d}",
                contacts=phase < 0.5,
                dt=dt,
                base_height=np.full(T, 0.3),
                roll=np.zeros(T),
                pitch=np.zeros(T),
                falls=0,
                episodes=4,
                forward_speed=0.6,
            )
        )
    return out


@pytest.mark.skipif(not HAVE_GAIT_METRICS, reason="needs maroesl_jax.rewards.gait_metrics (reward issue)")
def test_judge_uses_vlm_scores(tmp_path):
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.roles import DemoReference
    from maroesl_jax.design.vlm_judge import VLMJudge

    reply = (
        '```json\n{"candidates": [{"id": "r00-c00", "gait_pattern": 40, "stability": 50, "similarity": 45, '
        '"total": 44, "reason": "hops"}, {"id": "r00-c01", "gait_pattern": 90, "stability": 80, '
        '"similarity": 85, "total": 86, "reason": "close"}], "feedback": "raise the feet higher"}\n```'
    )
    demo = DemoReference(GaitSpec.for_gait("trot"), grid=np.zeros((60, 80, 3), np.uint8))
    with FakeVLMServer([completion(reply)]) as srv:
        ranking = VLMJudge(_client(srv, str(tmp_path)), OfflineJudge()).rank(demo, _rollouts())
        body = srv.chat_requests[0].body
    assert ranking.judge == "vlm" and ranking.scores == (44.0, 86.0) and ranking.best_id == "r00-c01"
    assert "raise the feet higher" in ranking.feedback and ranking.metrics  # offline numbers kept
    images = [
        p
        for m in body["messages"]
        if isinstance(m["content"], list)
        for p in m["content"]
        if p["type"] == "image_url"
    ]
    assert len(images) == 3  # demo grid + two contact plots (no rollout footage)
    assert_run_dir_complete(str(tmp_path), 1)


@pytest.mark.skipif(not HAVE_GAIT_METRICS, reason="needs maroesl_jax.rewards.gait_metrics (reward issue)")
@pytest.mark.parametrize(
    "reply",
    [
        '```json\n{"candidates": [{"id": "r00-c00", "total": 70}], "feedback": "x"}\n```',  # wrong count
        "They all look great!",
    ],
)
def test_judge_bad_reply_falls_back_to_offline(tmp_path, reply):
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.roles import DemoReference
    from maroesl_jax.design.vlm_judge import VLMJudge

    demo = DemoReference(GaitSpec.for_gait("trot"))
    rollouts = _rollouts()
    with FakeVLMServer([completion(reply)]) as srv:
        ranking = VLMJudge(_client(srv, str(tmp_path)), OfflineJudge()).rank(demo, rollouts)
    offline = OfflineJudge().rank(demo, rollouts)
    assert ranking.judge == "offline-fallback" and ranking.scores == offline.scores
    assert "unusable" in ranking.fallback_reason
    [note] = glob.glob(str(tmp_path / "vlm" / "*-judge-fallback.json"))
    with open(note) as f:
        assert json.load(f)["reason"] == ranking.fallback_reason
    assert ranking.best_id == "r00-c00"  # the trot matches the trot demo
    assert_run_dir_complete(str(tmp_path), 1)


@pytest.mark.skipif(not HAVE_GAIT_METRICS, reason="needs maroesl_jax.rewards.gait_metrics (reward issue)")
def test_judge_can_tile_contact_plots(tmp_path):
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.roles import DemoReference
    from maroesl_jax.design.vlm_judge import VLMJudge

    reply = (
        '{"candidates": [{"id": "r00-c00", "total": 80}, {"id": "r00-c01", "total": 20}], "feedback": "ok"}'
    )
    demo = DemoReference(GaitSpec.for_gait("trot"), grid=np.zeros((60, 80, 3), np.uint8))
    with FakeVLMServer([completion(reply)]) as srv:
        ranking = VLMJudge(_client(srv, str(tmp_path)), OfflineJudge(), tile_plots=True).rank(
            demo, _rollouts()
        )
        body = srv.chat_requests[0].body
    images = [
        p
        for m in body["messages"]
        if isinstance(m["content"], list)
        for p in m["content"]
        if p["type"] == "image_url"
    ]
    assert len(images) == 2 and ranking.judge == "vlm"  # demo grid + one tiled plot image


@pytest.mark.skipif(not (HAVE_GAIT_METRICS and HAVE_TEMPLATES), reason="needs the reward issue's modules")
def test_replayed_designer_and_judge_round(tmp_path):
    """make_roles on one client: a recorded round (designer + judge) replays with zero HTTP requests."""
    from maroesl_jax.design import DemoReference, make_roles

    judge_reply = (
        '{"candidates": [{"id": "r00-c00", "total": 35}, {"id": "r00-c01", "total": 75}], "feedback": "f"}'
    )
    cache = str(tmp_path / "cache")

    def one_round(srv, run_dir, mode):
        cfg = VLMConfig(
            base_url=srv.base_url,
            model="fake-vlm",
            api_key_env="MAROESL_UNSET_KEY",
            n_samples=2,
            image_size=96,
            replay_dir=cache,
            cache_mode=mode,
            max_retries=0,
        )
        designer, judge = make_roles(cfg, run_dir)
        assert designer.client is judge.client  # one numbered record, one usage count
        cands = designer.propose(_context(), 2)
        ranking = judge.rank(DemoReference(GaitSpec.for_gait("trot")), _rollouts())
        return cands, ranking, designer.client

    with FakeVLMServer([completion(GOOD_REPLY, GOOD_REPLY), completion(judge_reply)]) as srv:
        c1, r1, _ = one_round(srv, str(tmp_path / "run1"), "readwrite")
        assert len(srv.chat_requests) == 2
    with FakeVLMServer([]) as srv:
        c2, r2, client = one_round(srv, str(tmp_path / "run2"), "replay")
        assert srv.received == []
    assert [c.to_dict() for c in c2] == [c.to_dict() for c in c1]
    assert r2.to_dict() == r1.to_dict() and r2.judge == "vlm" and r2.best_id == "r00-c01"
    assert client.usage.requests == 0 and client.usage.replayed == 2
    names = sorted(os.path.basename(p) for p in glob.glob(str(tmp_path / "run2" / "vlm" / "*-request.json")))
    assert names == ["00001-designer-r00-request.json", "00002-judge-request.json"]


def test_vlm_config_needs_a_run_dir():
    from maroesl_jax.design import make_roles
    from maroesl_jax.design.vlm_client import VLMConfigError

    with pytest.raises(VLMConfigError, match="run directory"):
        make_roles(VLMConfig(base_url="http://127.0.0.1:9/v1", model="m"))


@pytest.mark.skipif(not HAVE_GAIT_METRICS, reason="needs maroesl_jax.rewards.gait_metrics (reward issue)")
def test_judge_falls_back_when_the_server_keeps_failing(tmp_path):
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.roles import DemoReference
    from maroesl_jax.design.vlm_judge import VLMJudge

    with FakeVLMServer([error(503, "busy"), error(503, "busy")]) as srv:
        ranking = VLMJudge(_client(srv, str(tmp_path)), OfflineJudge()).rank(
            DemoReference(GaitSpec()), _rollouts()
        )
        n = len(srv.chat_requests)
    assert ranking.judge == "offline-fallback" and "503" in ranking.fallback_reason
    assert glob.glob(str(tmp_path / "vlm" / "00001-judge-fallback.json"))  # next to the failed exchange
    assert_run_dir_complete(str(tmp_path), n)
