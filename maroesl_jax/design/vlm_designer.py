"""The VLM as reward designer: frames + environment description in, candidate rewards out.

One request asks for k samples. Each reply is parsed for code and compiled; a reply that
yields no compilable reward gets one repair round (the compiler's message is sent back,
nothing of the code has run), then counts as failed with its reason kept. From round 1 on,
the conversation is SDS-style: [system, first user message with the frame grid, assistant =
last round's best code, user = its feedback].

Transport failures that persist past the client's retries (timeouts, 5xx, 429, refused
connections) fall back to the offline designer when one is given, so a run keeps going;
configuration errors (bad key, unknown model, replay miss) always raise, since silently
ignoring the configured VLM would hide them.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable

from maroesl_jax.design import prompts
from maroesl_jax.design.parsing import extract_code, extract_gait_spec, extract_rationale, strip_thinking
from maroesl_jax.design.vlm_client import (
    ImagePart,
    Message,
    VLMAuthError,
    VLMClient,
    VLMConfigError,
    VLMError,
    VLMModelNotFound,
    VLMReplayMiss,
)
from maroesl_jax.roles import CandidateReward, DesignContext, Designer, RoundFeedback

log = logging.getLogger(__name__)

# Errors that mean "the configuration is wrong": never papered over by a fallback.
FATAL_ERRORS = (VLMAuthError, VLMModelNotFound, VLMConfigError, VLMReplayMiss)
MAX_GRID_FRAMES = 16  # when no grid is given, at most this many single frames are attached
# The judge's numbers worth a reward writer's attention (offline-judge names), in this order.
PROMPT_METRICS = (
    "stride_hz",
    "stride_hz_target",
    "duty",
    "duty_target",
    "phase_error",
    "offset_FR",
    "offset_RL",
    "offset_RR",
    "fall_rate",
    "height_mean",
    "height_target",
    "height_std",
    "roll_std",
    "pitch_std",
    "forward_speed",
    "speed_target",
    "keypoint_dtw",
    "score_gait",
    "score_stability",
    "score_similarity",
)


def candidate_id(round_index: int, i: int) -> str:
    return f"r{round_index:02d}-c{i:02d}"


def default_compile_fn() -> Callable[[str], object]:
    from maroesl_jax.rewards.compiler import compile_reward  # late: the reward package is heavy (jax)

    return compile_reward


def compile_error_type() -> type[BaseException]:
    from maroesl_jax.rewards.compiler import RewardCompileError

    return RewardCompileError


def _outcome_text(prev: RoundFeedback) -> str:
    if prev.compile_error:
        return f"It failed to compile:\n{prev.compile_error}"
    parts = []
    if prev.score is not None:
        parts.append(f"It scored {prev.score:.0f}/100 with the judge.")
    if prev.feedback:
        parts.append(f"The judge's feedback:\n{prev.feedback}")
    if prev.metrics:
        shown = {k: prev.metrics[k] for k in PROMPT_METRICS if k in prev.metrics} or dict(prev.metrics)
        parts.append("Measurements of the trained policy:\n" + prompts.format_metrics(shown))
    if prev.component_traces:
        parts.append(
            "Reward terms during training (10 samples along training, then max, mean, min):\n"
            + prompts.format_traces(prev.component_traces)
        )
    return "\n\n".join(parts) or "No measurements are available for it."


def designer_messages(context: DesignContext, reward_format: str, reward_example: str) -> list[Message]:
    """The chat for one design round (see the module docstring for its shape)."""
    p = prompts.load_prompt("designer")
    system = p.render("system", reward_format=reward_format, reward_example=reward_example.strip("\n"))
    images: list[ImagePart] = []
    if context.grid is not None:
        images.append(ImagePart(context.grid))
        count = f"{len(context.frames)} " if context.frames else ""
        image_note = (
            f"The image is a grid of {count}frames from the video, chosen where the motion is largest, "
            "in time order from left to right and top to bottom."
        )
    elif context.frames:
        images = [ImagePart(f, f"frame {i + 1}:") for i, f in enumerate(context.frames[:MAX_GRID_FRAMES])]
        image_note = (
            f"The {len(images)} images are frames from the video, chosen where the motion is largest, "
            "in time order."
        )
    else:
        image_note = "No image of the video is available; rely on the gait analysis."
    text = p.render(
        "user",
        env_description=context.env_description,
        reward_state_doc=context.reward_state_doc,
        task_hint=context.task_hint or "Imitate the gait in the video while moving forward.",
        gait_analysis=context.analysis_text
        or prompts.describe_gait(context.gait_spec, context.gait_confidence),
        image_note=image_note,
    )
    if context.fixed_task is not None:  # phase 2: the data's clock and command
        text += "\n" + p.render(
            "fixed_task",
            stride_hz=f"{context.fixed_task.stride_hz:.2f}",
            forward_speed=f"{context.fixed_task.forward_speed:.2f}",
        )
    messages = [Message.text("system", system), Message("user", (text, *images))]
    if context.previous is not None:
        prev = context.previous
        messages.append(Message.text("assistant", f"```python\n{prev.candidate.source.strip()}\n```"))
        messages.append(Message.text("user", p.render("feedback", outcome=_outcome_text(prev))))
    return messages


@dataclasses.dataclass
class VLMDesigner:
    """Designer backed by a VLMClient.

    compile_fn: source -> compiled reward, raising `compile_error` on rejection (defaults:
    maroesl_jax.rewards.compile_reward / RewardCompileError).
    fallback: designer used when the VLM cannot be reached (None: raise instead).
    """

    client: VLMClient
    compile_fn: Callable[[str], object] | None = None
    compile_error: type[BaseException] | None = None
    fallback: Designer | None = None

    def _compile(self, source: str) -> str | None:
        """None when the source compiles, else the compiler's message."""
        fn = self.compile_fn or default_compile_fn()
        err_type = self.compile_error or compile_error_type()
        try:
            fn(source)
        except err_type as e:
            return str(e)
        return None

    def propose(self, context: DesignContext, k: int) -> list[CandidateReward]:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        reward_format, reward_example = (
            prompts.reward_format_text(),
            prompts.reward_example_text(context.gait_spec),
        )
        messages = designer_messages(context, reward_format, reward_example)
        tag = f"designer-r{context.round_index:02d}"
        try:
            result = self.client.chat(messages, n=k, tag=tag)
        except FATAL_ERRORS:
            raise
        except VLMError as e:
            if self.fallback is None:
                raise
            return self._fall_back(context, k, f"VLM designer request failed: {e}")
        return [
            self._candidate(context, messages, text, candidate_id(context.round_index, i), tag)
            for i, text in enumerate(result.texts)
        ]

    def _fall_back(self, context: DesignContext, k: int, reason: str) -> list[CandidateReward]:
        assert self.fallback is not None
        log.warning("%s; using the offline designer for round %d", reason, context.round_index)
        return [
            dataclasses.replace(c, origin="offline-fallback", rationale=f"[{reason}] {c.rationale}")
            for c in self.fallback.propose(context, k)
        ]

    def _problem(self, text: str) -> tuple[str | None, str | None]:
        """(code, None) when the reply holds compilable code, else (code or None, reason)."""
        if not strip_thinking(text).strip():
            return None, "the reply is empty"
        code = extract_code(text)
        if code is None:
            return None, "the reply contains no reward code (expected one ```python block with a def)"
        error = self._compile(code)
        return code, (None if error is None else f"the compiler rejected the reward:\n{error}")

    def _candidate(
        self, context: DesignContext, messages: list[Message], text: str, cid: str, tag: str
    ) -> CandidateReward:
        code, problem = self._problem(text)
        rationale = extract_rationale(text)
        spec = extract_gait_spec(text, context.gait_spec) or context.gait_spec
        if problem is None:
            assert code is not None
            return CandidateReward(cid, code, rationale, spec, origin="vlm")
        # One repair round, with the reason (compiler message) the model can act on.
        repair = messages + [
            Message.text("assistant", text.strip() or "(empty reply)"),
            Message.text("user", prompts.load_prompt("designer").render("repair", error=problem)),
        ]
        try:
            fixed = self.client.chat(repair, n=1, tag=f"{tag}-repair-{cid}").texts[0]
        except FATAL_ERRORS:
            raise
        except VLMError as e:
            return CandidateReward(
                cid,
                code or text,
                rationale,
                spec,
                origin="vlm",
                error=f"{problem}\n(the repair request failed: {e})",
            )
        code2, problem2 = self._problem(fixed)
        if problem2 is None:
            assert code2 is not None
            spec2 = extract_gait_spec(fixed, context.gait_spec) or spec
            note = f"[repaired once; first attempt: {problem.splitlines()[0]}] "
            return CandidateReward(
                cid, code2, note + (extract_rationale(fixed) or rationale), spec2, origin="vlm"
            )
        return CandidateReward(
            cid,
            code2 or code or text,
            rationale,
            spec,
            origin="vlm",
            error=f"failed after one repair round: {problem2}\n(first attempt: {problem})",
        )
