"""DTW gait matrix: is every demo clip nearest (keypoint DTW) to a rollout of its own gait?
One JSON line on stdout.

    python experiments/dtw_gait_matrix.py          # demos/ clips, runs/gaits/policy_<gait> where present
    python experiments/dtw_gait_matrix.py --demos DIR --policy trot=runs/trot/final --policy pace=DIR
    python experiments/dtw_gait_matrix.py --policy bound=none               # bound as playback

Rows: one rollout per gait (trot, pace, bound, pronk). A gait with a policy (--policy GAIT=DIR,
a save_policy or run folder) is rolled out in CPU MuJoCo with its stored GaitSpec and
env params, nominal physics, no pushes, no observation noise (deterministic, so one episode
is enough); a rollout that falls on the full-collision model is rerun with feet-only
collisions (the training contact set) and says so. A gait without a policy is kinematic
playback of `GaitSpec.for_gait(gait)` (the spec a policy would be trained on, not the clip's
own spec) at the policy control rate. Columns: the clips <demos>/<gait>.json (ground truth of
`maroesl demo-clips`). Each cell is the mean keypoint DTW over rollout windows as long as
the clip, starting at --window-starts seconds.

Setups (all reported; "clip_camera_motion" is what sim2sim.demo_dtw and `learn` use now,
"side_pose" what they used before):
  side_pose           model "side" camera (trackcom: follows the COM, 1.6 m, level),
                      keypoint_dtw's per-frame normalised pose
  clip_camera         the clip's own camera, moved along x to frame the rollout where the clip
                      frames the robot, per-frame normalised pose
  side_motion         "side" camera, motion features (dtw.motion_features)
  clip_camera_motion  clip camera + motion features
Motion features drop the policy's standing posture (time-mean pose) and the stride amplitude
(RMS motion; it scales with speed, and the policies are trained at one commanded speed while
the clips play others), and keep the body's bob, which per-frame centring removes.

Verdict per setup: per clip the argmin row and whether it is the clip's gait, with the margin
(runner-up minus best); pass_all over all rows, and pass_policy_rows restricted to policy rows
(playback of the reference that made a clip is close to it by construction).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import numpy as np

GAITS = ("trot", "pace", "bound", "pronk")
DEFAULT_DEMOS = "demos"  # what `maroesl demo-clips --out demos` writes
# what `benchmarks/ppo_gait.py --gait trot,bound,pronk --run-dir runs/gaits` writes; used where present
DEFAULT_POLICIES = {g: f"runs/gaits/policy_{g}" for g in GAITS}
SETUPS = {
    "side_pose": ("side", "pose"),
    "clip_camera": ("clip", "pose"),
    "side_motion": ("side", "motion"),
    "clip_camera_motion": ("clip", "motion"),
}


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", default=DEFAULT_DEMOS, help="folder with <gait>.json clip ground truth")
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="GAIT=DIR",
        help="policy for a gait (repeatable); DIR 'none' = kinematic playback",
    )
    p.add_argument("--episode-s", type=float, default=8.0)
    p.add_argument("--window-starts", default="1,2,3", help="rollout window starts, s (comma separated)")
    p.add_argument("--band", type=float, default=0.1, help="Sakoe-Chiba band, fraction of the sequence")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def policy_paths(overrides: list[str]) -> dict[str, str | None]:
    paths: dict[str, str | None] = {g: p if os.path.isdir(p) else None for g, p in DEFAULT_POLICIES.items()}
    for item in overrides:
        gait, sep, path = item.partition("=")
        if not sep or gait not in GAITS:
            raise ValueError(f"--policy takes GAIT=DIR with GAIT in {GAITS}, got {item!r}")
        paths[gait] = None if path.lower() == "none" else path
    return paths


# ----------------------------------------------------------------------------- rows


def policy_rollout(path: str, episode_s: float, seed: int = 0):
    """(RolloutArrays [T, 1, ...], row info) of a policy in CPU MuJoCo, deterministic."""
    from maroesl_jax.evaluation import sim2sim as S

    _, policy_fn, info = S.load_policy_any(path)
    if info["kind"] == "export":
        raise ValueError(
            f"{path}: an export folder has no env params here; pass the save_policy or run folder"
        )
    params, spec = info["env_params"], info["gait_spec"]
    row = dict(kind="policy", path=os.path.abspath(path), gait_spec=spec.to_dict() if spec else None)
    for collision in ("full", "feet"):
        cfg = S.Sim2SimConfig(
            n_episodes=1,
            episode_s=episode_s,
            randomize=False,
            pushes=False,
            obs_noise=False,
            collision=collision,
            seed=seed,
        )
        rep, arr = S.run_cpu(policy_fn, params, spec, cfg)
        row[f"falls_{collision}"] = rep.falls
        if rep.falls == 0:
            break
    row.update(
        collision=collision,
        commanded_speed=rep.commanded_speed,
        forward_speed=rep.mean_forward_speed,
        gait_class=rep.gait_class,
        stride_hz=rep.stride_hz,
        gait_score=rep.gait_score,
    )
    return arr, row


def playback_rollout(gait: str, episode_s: float, ctrl_dt: float = 0.02):
    """Kinematic playback of the gait's default reference motion, shaped like a rollout."""
    from maroesl_jax.evaluation.keypoints import reference_qpos
    from maroesl_jax.evaluation.sim2sim import RolloutArrays
    from maroesl_jax.gait import GaitSpec

    spec = GaitSpec.for_gait(gait)
    qpos = reference_qpos(spec, episode_s, 1.0 / ctrl_dt)[:, None]
    T = len(qpos)
    z = lambda *s: np.zeros((T, 1) + s)  # noqa: E731
    arr = RolloutArrays(
        qpos=qpos,
        base_lin_vel=z(3),
        contacts=z(4).astype(bool),
        foot_height=z(4),
        command=z(3),
        terminated=np.zeros((T, 1), bool),
        dt=ctrl_dt,
    )
    return arr, dict(
        kind="playback", gait_spec=spec.to_dict(), forward_speed=spec.forward_speed, stride_hz=spec.stride_hz
    )


# ----------------------------------------------------------------------------- tracks and features


def rollout_points(model, qpos: np.ndarray, truth: dict, camera: str) -> np.ndarray:
    """[T, K, 2] keypoint pixels of qpos [T, nq] through the model's side camera or the clip's camera."""
    from maroesl_jax.evaluation.keypoints import clip_camera, project_qpos

    view = clip_camera(truth, qpos[:, 0]) if camera == "clip" else camera
    return project_qpos(model, qpos, 1.0, camera=view, size=tuple(truth["size"])).points


def features(points: np.ndarray, kind: str) -> np.ndarray:
    """[T, 2K] features of pixel tracks [T, K, 2]: "pose" (keypoint_dtw's per-frame
    normalisation) or "motion" (dtw.motion_features)."""
    from maroesl_jax.evaluation.dtw import track_features

    return track_features(points, kind)


# ----------------------------------------------------------------------------- matrix and verdict


def dtw_matrices(rollouts: dict, truths: dict, window_starts, band: float = 0.1, setups=SETUPS) -> dict:
    """{setup: [rows, cols] mean DTW over windows}. rollouts: {row: RolloutArrays (slot 0)};
    truths: {col: clip ground truth dict}."""
    from maroesl_jax.env.go2_model import load_mj_model
    from maroesl_jax.evaluation.dtw import dtw_distance
    from maroesl_jax.evaluation.keypoints import KeypointTrack

    model = load_mj_model("full")
    out = {s: np.zeros((len(rollouts), len(truths))) for s in setups}
    for j, truth in enumerate(truths.values()):
        clip = KeypointTrack.from_ground_truth(truth)
        clip_f = {kind: features(clip.points, kind) for kind in ("pose", "motion")}
        for i, arr in enumerate(rollouts.values()):
            fps = 1.0 / arr.dt
            length = int(round(len(clip.points) / clip.fps * fps))
            windows = []
            for s0 in window_starts:
                k = int(round(s0 * fps))
                if k + length > len(arr.qpos):
                    raise ValueError(
                        f"window at {s0} s runs past the rollout ({len(arr.qpos) * arr.dt:.1f} s)"
                    )
                windows.append(arr.qpos[k : k + length, 0])
            points = {
                cam: [rollout_points(model, q, truth, cam) for q in windows] for cam in ("side", "clip")
            }
            for name, (cam, kind) in setups.items():
                out[name][i, j] = np.mean(
                    [
                        dtw_distance(
                            clip_f[kind], features(p, kind), band=band, fps_a=clip.fps, fps_b=fps
                        ).distance
                        for p in points[cam]
                    ]
                )
    return out


def verdict(matrix: np.ndarray, rows: list, cols: list, policy_rows: list) -> dict:
    """Per clip: nearest row, whether it is the clip's gait, margin; over all rows and over
    policy rows only (clips without a policy row are left out of the latter)."""

    def judge(keep):
        idx = [i for i, r in enumerate(rows) if r in keep]
        per, ok = {}, []
        for j, col in enumerate(cols):
            if col not in keep:
                continue
            d = matrix[idx, j]
            order = np.argsort(d)
            best = rows[idx[order[0]]]
            per[col] = dict(
                nearest=best,
                correct=best == col,
                margin=float(d[order[1]] - d[order[0]]) if len(d) > 1 else None,
            )
            ok.append(best == col)
        return per, (bool(all(ok)) if ok else None)

    per_all, pass_all = judge(set(rows))
    per_pol, pass_pol = judge(set(policy_rows))
    return dict(per_clip=per_all, pass_all=pass_all, per_clip_policy_rows=per_pol, pass_policy_rows=pass_pol)


def markdown(name: str, matrix: np.ndarray, rows: list, cols: list, kinds: dict, v: dict) -> str:
    lines = [
        f"**{name}** (rows: rollouts, columns: clips; bold: nearest rollout per clip)",
        "",
        "| rollout \\ clip | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    best = matrix.argmin(axis=0)
    for i, r in enumerate(rows):
        cells = [f"**{x:.3f}**" if best[j] == i else f"{x:.3f}" for j, x in enumerate(matrix[i])]
        lines.append(f"| {r} ({kinds[r]}) | " + " | ".join(cells) + " |")
    lines.append(
        "| nearest is own gait | "
        + " | ".join("yes" if v["per_clip"][c]["correct"] else "NO" for c in cols)
        + " |"
    )
    lines += ["", f"pass (all rows): {v['pass_all']}; pass (policy rows only): {v['pass_policy_rows']}"]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = _parse(argv)
    try:
        paths = policy_paths(args.policy)
        starts = [float(s) for s in args.window_starts.split(",") if s.strip()]
        truths = {}
        for g in GAITS:
            with open(os.path.join(args.demos, f"{g}.json")) as f:
                truths[g] = json.load(f)
    except (ValueError, OSError) as e:
        print(f"dtw_gait_matrix: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rollouts, info = {}, {}
    with contextlib.redirect_stdout(
        sys.stderr
    ):  # imports print notes ("Failed to import warp"); stdout is the JSON
        for g in GAITS:
            if paths[g]:
                rollouts[g], info[g] = policy_rollout(paths[g], args.episode_s, args.seed)
            else:
                rollouts[g], info[g] = playback_rollout(g, args.episode_s)
    rows, cols = list(rollouts), list(truths)
    kinds = {r: info[r]["kind"] for r in rows}
    policy_rows = [r for r in rows if kinds[r] == "policy"]
    mats = dtw_matrices(rollouts, truths, starts, band=args.band)
    setups = {}
    for name, m in mats.items():
        v = verdict(m, rows, cols, policy_rows)
        setups[name] = dict(
            camera=SETUPS[name][0],
            features=SETUPS[name][1],
            matrix=np.round(m, 4).tolist(),
            **v,
            markdown=markdown(name, m, rows, cols, kinds, v),
        )
    clips = {
        c: dict(gait_spec=t["gait_spec"], fps=t["fps"], seconds=t["seconds"], camera_mode=t["camera_mode"])
        for c, t in truths.items()
    }
    results = dict(
        rows=rows,
        cols=cols,
        row_info=info,
        playback_rows=[r for r in rows if kinds[r] == "playback"],
        clips=clips,
        protocol=dict(
            episode_s=args.episode_s,
            window_starts=starts,
            band=args.band,
            simulator="cpu_mujoco, nominal physics, no pushes, no obs noise",
        ),
        setups=setups,
        wall_s=round(time.perf_counter() - t0, 1),
    )
    results["pass"] = {
        n: dict(all_rows=s["pass_all"], policy_rows=s["pass_policy_rows"]) for n, s in setups.items()
    }
    results["notes"] = [
        f"{r}: kinematic playback of GaitSpec.for_gait({r!r}) (no policy)" for r in results["playback_rows"]
    ]
    results["notes"] += [
        f"{r}: fell {info[r]['falls_full']}x on the full-collision model; feet-only collisions used"
        for r in policy_rows
        if info[r]["collision"] != "full"
    ]
    results["markdown"] = "\n\n".join(s["markdown"] for s in setups.values())
    print(json.dumps(results, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
