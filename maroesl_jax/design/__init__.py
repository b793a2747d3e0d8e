"""The designer (writes candidate rewards) and the judge (ranks trained candidates).

Two implementations of each role behind one interface (roles.Designer / roles.Judge):
- offline (default, no configuration, no network): OfflineDesigner builds rewards from the
  reward templates and the video's gait analysis; OfflineJudge scores rollouts by numbers.
- VLM: VLMDesigner / VLMJudge talk to any OpenAI-compatible chat-completions server (hosted,
  vLLM, Ollama, LM Studio) through VLMClient, with the offline ones as fallbacks.

`make_roles(vlm_config, run_dir)` gives both, sharing one client (one numbered record of
requests under <run_dir>/vlm/ and one usage count); `make_roles()` gives the offline pair.
"""

from __future__ import annotations

import os

from maroesl_jax.design.offline_judge import OfflineJudge, OfflineJudgeConfig
from maroesl_jax.design.vlm_client import (
    VLMAuthError,
    VLMBadResponse,
    VLMClient,
    VLMConfig,
    VLMConfigError,
    VLMConnectionError,
    VLMError,
    VLMModelNotFound,
    VLMRateLimited,
    VLMReplayMiss,
    VLMRequestError,
    VLMServerError,
    VLMTimeout,
)
from maroesl_jax.roles import (
    CandidateReward,
    DemoReference,
    DesignContext,
    Designer,
    Judge,
    Ranking,
    RolloutSummary,
    RoundFeedback,
    load_candidates,
    save_candidates,
)

__all__ = [
    "CandidateReward",
    "DemoReference",
    "DesignContext",
    "Designer",
    "Judge",
    "Ranking",
    "RolloutSummary",
    "RoundFeedback",
    "OfflineDesigner",
    "OfflineDesignerConfig",
    "OfflineJudge",
    "OfflineJudgeConfig",
    "VLMClient",
    "VLMConfig",
    "VLMDesigner",
    "VLMJudge",
    "VLMError",
    "VLMAuthError",
    "VLMBadResponse",
    "VLMConfigError",
    "VLMConnectionError",
    "VLMModelNotFound",
    "VLMRateLimited",
    "VLMReplayMiss",
    "VLMRequestError",
    "VLMServerError",
    "VLMTimeout",
    "make_roles",
    "context_from_analysis",
    "load_candidates",
    "save_candidates",
]


def __getattr__(name: str):
    # The designers import the reward templates (and with them jax); load them on first use.
    if name in ("OfflineDesigner", "OfflineDesignerConfig"):
        from maroesl_jax.design import offline_designer

        return getattr(offline_designer, name)
    if name == "VLMDesigner":
        from maroesl_jax.design.vlm_designer import VLMDesigner

        return VLMDesigner
    if name == "VLMJudge":
        from maroesl_jax.design.vlm_judge import VLMJudge

        return VLMJudge
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_roles(
    vlm: VLMConfig | None = None,
    run_dir: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    vlm_designer: bool = True,
    vlm_judge: bool = True,
    tile_plots: bool = False,
    judge_config: OfflineJudgeConfig | None = None,
) -> tuple[Designer, Judge]:
    """(designer, judge). Without `vlm`: the offline pair. With it: VLM roles (each can be turned
    off) on one shared client, falling back to the offline ones when the server cannot be reached.
    tile_plots: the VLM judge sends all contact plots as one image (servers with an image cap)."""
    from maroesl_jax.design.offline_designer import OfflineDesigner, OfflineDesignerConfig

    offline_designer = OfflineDesigner(OfflineDesignerConfig(seed=seed))
    offline_judge = OfflineJudge(judge_config or OfflineJudgeConfig())
    if vlm is None or not (vlm_designer or vlm_judge):
        return offline_designer, offline_judge
    if run_dir is None:
        raise VLMConfigError(
            "a VLM needs a run directory: every request and reply is saved under <run_dir>/vlm/"
        )
    from maroesl_jax.design.vlm_designer import VLMDesigner
    from maroesl_jax.design.vlm_judge import VLMJudge

    client = VLMClient(vlm, run_dir)
    designer: Designer = VLMDesigner(client, fallback=offline_designer) if vlm_designer else offline_designer
    judge: Judge = VLMJudge(client, offline_judge, tile_plots=tile_plots) if vlm_judge else offline_judge
    return designer, judge


def context_from_analysis(
    analysis, *, grid=None, frames=(), task_hint: str = "", env_description: str | None = None
) -> DesignContext:
    """Round-0 DesignContext from a `maroesl_jax.video.analysis.VideoAnalysis` (duck-typed:
    gait_spec, gait_confidence, and optionally gait / stride_hz for the analysis text)."""
    from maroesl_jax.design import prompts
    from maroesl_jax.env.reward_state import reward_state_doc

    spec = analysis.gait_spec
    conf = getattr(analysis, "gait_confidence", None)
    text = prompts.describe_gait(spec, conf)
    return DesignContext(
        env_description=env_description or prompts.default_env_description(),
        reward_state_doc=reward_state_doc(),
        task_hint=task_hint,
        gait_spec=spec,
        gait_confidence=conf,
        analysis_text=text,
        grid=grid,
        frames=tuple(frames),
    )
