"""Starting a run: the inputs checked, run.json (what a run directory was started with: video, mode,
hints, settings, versions, and whether a rerun with other arguments may resume it), the analyze
stage, and the run context the later stages read.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import jax

from maroesl_jax.fileio import read_jsonl, writable_dir
from maroesl_jax.pipeline.analyze import Analysis, analysis_view, analyze_video
from maroesl_jax.pipeline.config import LearnConfig, config_to_dict, preset
from maroesl_jax.pipeline.final import clip_leg_features
from maroesl_jax.gait import GaitSpec
from maroesl_jax.compile_cache import BUILD_THREAD
from maroesl_jax.pipeline.run import Run, in_background, say
from maroesl_jax.pipeline.rundir import RunDir, RunDirError, file_sha256
from maroesl_jax.progress import waiting


def start_run(
    video: str | os.PathLike,
    out: str | os.PathLike,
    cfg: LearnConfig,
    mode: str,
    gait_hint: str | None,
    task_hint: str,
) -> Run:
    """Check the inputs, start (or resume) the run directory `out`, run the analyze stage, build
    the envs, the designer and the judge, and the designer's context from the analysis, and start
    the later stages' background builds (pipeline/precompile.py)."""
    from maroesl_jax.design import context_from_analysis, make_roles
    from maroesl_jax.design.prompts import env_description_from_params
    from maroesl_jax.pipeline import precompile
    from maroesl_jax.rewards.worker import default_worker
    from maroesl_jax.roles import DemoReference
    from maroesl_jax.video.io import VideoNotFoundError

    video = Path(video)
    if not video.exists():  # before the run dir is made: nothing to keep or resume
        raise VideoNotFoundError(
            video,
            "no such file; give the path of a video (mp4, avi, mov, ...), or make demo "
            "clips with `maroesl demo-clips --out demos`",
        )
    gait_hint, params, vlm = _validate_inputs(cfg, gait_hint)
    rd = RunDir(writable_dir(out))
    init_run_dir(rd, video, cfg, mode, gait_hint, task_hint)
    run = Run(
        rd=rd,
        cfg=cfg,
        video=video,
        mode=mode,
        gait_hint=gait_hint,
        task_hint=task_hint,
        key=jax.random.PRNGKey(cfg.seed),
    )
    # The reward sandbox's worker pays an `import jax` of its own before the first candidate
    # compiles, and the envs take seconds to build: both start now, beside the video analysis. With
    # --gait the programs' structure is known before the video is read (the template of the hinted
    # gait; the video gives only numbers, which are program inputs, unless its duty makes the gait a
    # flight gait: then a stage compiles its own), so their builds start now too. A clip refused by
    # the analysis then ends the run with builds inside XLA, which cli.console_main leaves without
    # Python's shutdown (that aborted: CI, session 21).
    default_worker().start_soon()
    envs = in_background(_make_envs, params, name=f"{BUILD_THREAD}: envs")
    early = precompile.start(run, GaitSpec.for_gait(gait_hint), envs) if gait_hint else None
    run.stage("analyze", Analysis, lambda: analyze_video(run))
    run.analysis = analysis_view(rd)
    with waiting(f"[{mode}] building the MJX envs (training and evaluation)"):
        run.env, run.eval_env = envs.result()
    run.designer, run.judge = make_roles(
        vlm,
        run_dir=str(rd.path("design")),
        seed=cfg.seed,
        vlm_designer=cfg.design.designer == "vlm",
        vlm_judge=cfg.design.judge == "vlm",
    )
    # SDS shows its designer 64 uniformly sampled frames; MA-ROESL the motion-aware selection.
    # (With the offline designer the frames are not read, only the gait analysis.)
    grid = rd.path("frames", "grid_sds64.png" if mode == "sds" else "grid_motion.png")
    run.ctx = context_from_analysis(
        run.analysis, grid=str(grid), task_hint=task_hint, env_description=env_description_from_params(params)
    )
    run.demo = DemoReference(
        spec=run.analysis.gait_spec, grid=str(grid), gait_confidence=run.analysis.gait_confidence
    )
    run.precompiling = early or precompile.start(run, run.demo.spec, envs)
    if cfg.render and not rd.stage_done("final_eval"):  # the final video DTW's clip side: seconds of CPU
        run.clip_legs = in_background(clip_leg_features, video)
    return run


def _make_envs(params) -> tuple:
    """(training env, evaluation env). The judge and the final rollouts use the training model
    (feet-only collisions) with nominal physics but each episode's start drawn, so that n episodes
    are n; the stricter full-collision CPU check is maroesl_jax.evaluation.sim2sim."""
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import nominal_dynamics

    return go2.make_env(params), go2.make_env(nominal_dynamics(params))


def _validate_inputs(cfg: LearnConfig, gait_hint: str | None) -> tuple[str | None, Any, Any]:
    """Everything that can be checked before the run directory is touched: (gait, EnvParams, VLMConfig)."""
    from maroesl_jax.env.params import make_params
    from maroesl_jax.gait import canonical_gait

    gait = canonical_gait(gait_hint) if gait_hint else None
    params = make_params(cfg.env)
    vlm = None
    if cfg.design.designer == "vlm" or cfg.design.judge == "vlm":
        from maroesl_jax.design.vlm_client import VLMConfig

        path = Path(cfg.design.vlm_config)
        if not path.exists():
            raise ValueError(f"VLM config {path} does not exist; see docs/vlm.md for its fields")
        try:
            vlm = VLMConfig.from_dict(json.loads(path.read_text()))
        except json.JSONDecodeError as e:
            raise ValueError(f"VLM config {path} is not valid JSON: {e}") from e
    if cfg.design.phase2_rounds > 0 and not cfg.phase1.dataset.collect:
        raise ValueError(
            "phase 2 relabels the phase-1 dataset: set phase1.dataset.collect=true, or design.phase2_rounds=0"
        )
    if cfg.design.phase2_rounds == 0 and cfg.phase1.network != cfg.finetune.network:
        raise ValueError(
            "with design.phase2_rounds=0 phase 3 starts from a phase-1 policy: phase1.network and "
            "finetune.network must be equal"
        )
    return gait, params, vlm


def _versions() -> dict:
    import mujoco

    import maroesl_jax

    out = {
        "maroesl_jax": maroesl_jax.__version__,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "python": sys.version.split()[0],
        "device": str(jax.devices()[0].device_kind),
    }
    for name in ("flax", "optax", "orbax.checkpoint", "cv2"):
        try:
            out[name] = __import__(name, fromlist=["__version__"]).__version__
        except Exception:  # noqa: BLE001 - versions are informational
            pass
    return out


# Settings that change how fast a run goes, not what it computes: a resumed run may change them.
UNPINNED = ("precompile",)


def _pinned(config: dict | None) -> dict | None:
    return {k: v for k, v in config.items() if k not in UNPINNED} if isinstance(config, dict) else config


def init_run_dir(
    rd: RunDir, video: Path, cfg: LearnConfig, mode: str, gait_hint: str | None, task_hint: str
) -> None:
    """Write run.json and config.json for a new run; for an existing one, refuse changed arguments once
    it holds trained work (before that, start it over with the new ones)."""
    digest = file_sha256(video)
    record = rd.read_json("run.json")
    wanted = dict(
        mode=mode, video_sha256=digest, gait_hint=gait_hint, task_hint=task_hint, config=config_to_dict(cfg)
    )
    if record is not None:
        for k in ("mode", "video_sha256", "gait_hint", "task_hint", "config"):
            if k == "config":
                changed = config_differences(
                    _pinned(record.get(k)), _pinned(wanted[k]), _pinned(config_to_dict(preset(cfg.preset)))
                )
            else:
                changed = [] if record.get(k) == wanted[k] else [f"{record.get(k)} -> {wanted[k]}"]
            if changed and _holds_trained_work(rd):
                more = f" and {len(changed) - 5} more" if len(changed) > 5 else ""
                # A preset's defaults may have changed since (session 23: design.phase2_rounds).
                started = f" (or `--config {rd.root / 'config.json'}`, the settings it was started with)"
                raise RunDirError(
                    f"{rd.root} holds a run started with a different {k.replace('_', ' ')} "
                    f"({'; '.join(changed[:5])}{more}); resume it with the same "
                    f"arguments{started if k == 'config' else ''}, or pass a new --out directory for "
                    "the changed run"
                )
            if (
                changed
            ):  # nothing trained yet (e.g. a crash in the first training stage): start over, unpinned
                say(
                    f"[{mode}] {rd.root} holds a run that stopped before any training finished; starting it "
                    f"again with the new arguments ({'; '.join(changed[:3])})"
                )
                for marker in rd.root.joinpath("stages").glob("*.json"):
                    marker.unlink()
                break
        else:
            return
    rd.write_json(
        "run.json",
        dict(wanted, video=str(video), started=time.strftime("%Y-%m-%dT%H:%M:%S"), versions=_versions()),
    )
    rd.write_json("config.json", config_to_dict(cfg))


def _holds_trained_work(rd: RunDir) -> bool:
    """A finished stage beyond the video analysis and reward design, or a saved checkpoint or evaluation."""
    stages = [p.stem for p in rd.root.joinpath("stages").glob("*.json")]
    if any(s != "analyze" and not s.endswith("_design") for s in stages):
        return True
    return any(rec.get("event") == "saved" for rec in read_jsonl(rd.root / "events.jsonl"))


def config_differences(old, new, default=None, prefix: str = "") -> list[str]:
    """'section.field: old -> new' for each setting that differs. A setting that a newer version
    added (absent from the old record) differs only when set away from `default` (the preset's
    value, what the older version did): older run directories stay resumable, and a new setting
    asked of one is refused rather than silently ignored."""
    if isinstance(old, dict) and isinstance(new, dict):
        default = default if isinstance(default, dict) else {}
        out = [
            d
            for k, v in old.items()
            for d in (
                config_differences(v, new[k], default.get(k), f"{prefix}{k}.")
                if k in new
                else [f"{prefix}{k}: {v!r} -> (no longer a setting)"]
            )
        ]
        # Absent from the old record: a newer setting (a difference when set away from the preset)
        # or an entry of a free dict such as env (always one).
        return out + [
            f"{prefix}{k}: (not set when the run started) -> {v!r}"
            for k, v in new.items()
            if k not in old and (k not in default or v != default[k])
        ]
    return [] if old == new else [f"{prefix.rstrip('.')}: {old!r} -> {new!r}"]
