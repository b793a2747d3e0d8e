"""maroesl_jax.progress: plain lines in a log, one live line on a terminal, adaptive units."""

import io
import sys
import time

import numpy as np

from maroesl_jax import progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_amounts_have_adaptive_units():
    assert [progress.count(x) for x in (37, 999, 1000, 4096, 12345, 999_999, 1.25e6, 3.1e9)] == [
        "37",
        "999",
        "1.00k",
        "4.10k",
        "12.3k",
        "1.00M",
        "1.25M",
        "3.10G",
    ]


def test_a_wait_in_a_log_is_plain_lines_with_a_heartbeat(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    with progress.waiting("[ppo] compiling the PPO program", heartbeat_s=0.05):
        assert log.getvalue() == "[ppo] compiling the PPO program...\n"  # said before the wait
        time.sleep(0.2)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) >= 3
    assert "[ppo] compiling the PPO program: still going, 0 s" in lines
    with progress.waiting("quick"):
        pass
    assert log.getvalue().splitlines()[-1] == "quick..."  # a short wait ends without a 'done' line


def test_a_wait_on_a_terminal_is_one_live_line(monkeypatch):
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    with progress.waiting("rendering"):
        time.sleep(1.2)
    text = tty.getvalue()
    assert text.count("\n") == 1 and "\rrendering" not in text and "\r\033[Krendering... 1 s" in text
    assert text.endswith("rendering... done in 1 s\n")


def test_a_bar_is_a_line_per_update_in_a_log_and_redrawn_on_a_terminal(monkeypatch):
    for stream, live in ((io.StringIO(), False), (_Terminal(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        bar = progress.Bar("[iql] K=2", total=40)
        bar.update(20, note="q 0.1")
        bar.update(20)
        bar.close()
        text = stream.getvalue()
        assert ("\r" in text) == live and text.count("\n") == (1 if live else 2)
        assert "[iql] K=2 20/40 steps" in text and "[iql] K=2 40/40 steps" in text


def test_ppo_progress_at_tiny_sizes_shows_the_numbers():
    from maroesl_jax.ppo.logging import Progress

    metrics = {n: np.zeros((1, 2)) for n in ("episode_return", "step_reward", "falls")}
    line = Progress(2, stream=io.StringIO()).update(2, 128, 850.0, metrics)
    assert "| 128 steps | 850 steps/s |" in line
