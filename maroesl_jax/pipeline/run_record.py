"""run.json: what a run directory was started with (video, mode, hints, settings, versions), and
whether a rerun with other arguments may resume it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax

from maroesl_jax.fileio import read_jsonl
from maroesl_jax.pipeline.config import LearnConfig, config_to_dict, preset
from maroesl_jax.pipeline.run import say
from maroesl_jax.pipeline.rundir import RunDir, RunDirError, file_sha256


def _versions() -> dict:
    import mujoco

    import maroesl_jax

    out = {"maroesl_jax": maroesl_jax.__version__, "jax": jax.__version__, "mujoco": mujoco.__version__,
           "python": sys.version.split()[0], "device": str(jax.devices()[0].device_kind)}
    for name in ("flax", "optax", "orbax.checkpoint", "cv2"):
        try:
            out[name] = __import__(name, fromlist=["__version__"]).__version__
        except Exception:  # noqa: BLE001 - versions are informational
            pass
    return out


def init_run_dir(rd: RunDir, video: Path, cfg: LearnConfig, mode: str, gait_hint: str | None,
                 task_hint: str) -> None:
    """Write run.json and config.json for a new run; for an existing one, refuse changed arguments once
    it holds trained work (before that, start it over with the new ones)."""
    digest = file_sha256(video)
    record = rd.read_json("run.json")
    wanted = dict(mode=mode, video_sha256=digest, gait_hint=gait_hint, task_hint=task_hint,
                  config=config_to_dict(cfg))
    if record is not None:
        for k in ("mode", "video_sha256", "gait_hint", "task_hint", "config"):
            if k == "config":
                changed = config_differences(record.get(k), wanted[k], config_to_dict(preset(cfg.preset)))
            else:
                changed = [] if record.get(k) == wanted[k] else [f"{record.get(k)} -> {wanted[k]}"]
            if changed and _holds_trained_work(rd):
                more = f" and {len(changed) - 5} more" if len(changed) > 5 else ""
                raise RunDirError(
                    f"{rd.root} holds a run started with a different {k.replace('_', ' ')} "
                    f"({'; '.join(changed[:5])}{more}); resume it with the same "
                    f"arguments, or pass a new --out directory for the changed run")
            if changed:  # nothing trained yet (e.g. a crash in the first training stage): start over, unpinned
                say(f"[{mode}] {rd.root} holds a run that stopped before any training finished; starting it "
                     f"again with the new arguments ({'; '.join(changed[:3])})")
                for marker in rd.root.joinpath("stages").glob("*.json"):
                    marker.unlink()
                break
        else:
            return
    rd.write_json("run.json", dict(wanted, video=str(video), started=time.strftime("%Y-%m-%dT%H:%M:%S"),
                                   versions=_versions()))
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
        out = [d for k, v in old.items()
               for d in (config_differences(v, new[k], default.get(k), f"{prefix}{k}.") if k in new
                         else [f"{prefix}{k}: {v!r} -> (no longer a setting)"])]
        # Absent from the old record: a newer setting (a difference when set away from the preset)
        # or an entry of a free dict such as env (always one).
        return out + [f"{prefix}{k}: (not set when the run started) -> {v!r}" for k, v in new.items()
                      if k not in old and (k not in default or v != default[k])]
    return [] if old == new else [f"{prefix.rstrip('.')}: {old!r} -> {new!r}"]
