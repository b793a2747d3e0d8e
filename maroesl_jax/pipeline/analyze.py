"""The analyze stage: the video's motion scores, motion-aware frames, grids and gait estimate.

Writes analysis.json and frames/*.png; `analysis_view` reads the gait fields back for the later stages.
"""

from __future__ import annotations

import dataclasses
import types


from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.run import PipelineError, Run, StageRecord, say, with_set_speed
from maroesl_jax.pipeline.rundir import RunDir
from maroesl_jax.progress import waiting


@dataclasses.dataclass(frozen=True)
class Analysis(StageRecord):
    """The analyze stage's record: the gait read from the clip (analysis.json holds the whole analysis)."""

    gait: str
    gait_spec: GaitSpec  # what the rewards are written for: the video's gait, at design.forward_speed if set
    gait_confidence: float
    stride_hz: float | None
    n_frames: int
    fps: float
    n_corrupt: int  # frames that could not be decoded
    warning: str | None  # the gait could not be read (the VLM designer reads it from the frames)

    DECODE = dict(gait_spec=GaitSpec.from_dict)


def analyze_video(run: Run) -> Analysis:
    """The analyze stage: its files, and the summary its stage marker keeps."""
    from maroesl_jax.video import analysis as va
    from maroesl_jax.video import grid as vgrid
    from maroesl_jax.video.selection import SDS_NUM_FRAMES, uniform_indices

    with waiting(
        f"[analyze] reading {run.video.name}, scoring its motion (optical flow) and estimating the gait"
    ):
        clip = va.read_clip(run.video)
        result, _ = va.analyze_clip(clip, k=run.cfg.design.frames_k, gait_hint=run.gait_hint)
    if not result.shows_motion():
        raise PipelineError(result.no_motion_message())
    rd = run.rd
    vgrid.save_png(
        rd.path("frames", "grid_motion.png"), vgrid.make_grid(clip.frames, result.frames_motion, fps=clip.fps)
    )
    vgrid.save_png(
        rd.path("frames", "grid_uniform.png"),
        vgrid.make_grid(clip.frames, result.frames_uniform, fps=clip.fps),
    )
    sds = uniform_indices(len(clip.frames), min(SDS_NUM_FRAMES, len(clip.frames)))
    vgrid.save_png(rd.path("frames", "grid_sds64.png"), vgrid.make_grid(clip.frames, sds, fps=clip.fps))
    vgrid.save_png(
        rd.path("frames", "selection.png"),
        vgrid.comparison_figure(
            clip.frames,
            result.motion_scores,
            result.frames_motion,
            result.frames_uniform,
            result.selection_reasons,
            fps=clip.fps,
        ),
    )
    d = result.to_json_dict()
    spec, speed = result.gait_spec, run.cfg.design.forward_speed
    measured = result.speed_body_lengths_per_s is not None
    d["forward_speed_source"] = (
        "design.forward_speed"
        if speed is not None
        else "video"
        if measured
        else f"{spec.name} default (the video gave no speed)"
    )
    if speed is not None:
        d["forward_speed_from_video"] = spec.forward_speed if measured else None
        spec = with_set_speed(run, spec)
    d["gait_spec"] = spec.to_dict()
    rd.write_json("analysis.json", d)
    warn = None
    if not run.gait_hint and not result.gait_is_clear():
        if run.cfg.design.designer == "offline":  # it trains what the analysis read: no guessing
            raise va.GaitUnclearError(run.video, va.unclear_gait_message(result))
        warn = (
            f"the video analysis is unsure: {va.unclear_gait_reason(result)}; the VLM designer reads the gait from the "
            f"frames. Pass --gait to say which gait the clip shows"
        )
        say(f"[analyze] warning: {warn}")
    return Analysis(
        gait=result.gait,
        gait_spec=spec,
        gait_confidence=result.gait_confidence,
        stride_hz=result.stride_hz,
        n_frames=result.n_frames,
        fps=result.fps,
        n_corrupt=result.n_corrupt,
        warning=warn,
    )


def analysis_view(rd: RunDir) -> types.SimpleNamespace:
    """analysis.json's gait fields (and the whole record as `raw`), as the design context reads them."""
    d = rd.read_json("analysis.json")
    spec = GaitSpec.from_dict(d["gait_spec"])
    return types.SimpleNamespace(
        gait_spec=spec,
        gait_confidence=d.get("gait_confidence"),
        gait=d.get("gait"),
        stride_hz=d.get("stride_hz"),
        raw=d,
    )
