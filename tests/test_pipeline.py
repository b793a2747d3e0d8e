"""The `learn` pipeline end to end on a CPU (tiny preset), resume after a kill, and bad input."""

import dataclasses
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numerics_env
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# Phase 1 runs 2 chunks with a checkpoint after each, so a kill can land between them.
# --gait: from a side view of our renders trot and pace look alike, and learn trains no guess.
TINY = [
    "--preset",
    "tiny",
    "--gait",
    "trot",
    "--set",
    "phase1.num_iterations=4",
    "--set",
    "phase1.checkpoint_every=2",
    # The speed the analysis read when the fingerprint was recorded: the fingerprint guards the
    # training, and a change in the video reading (session 22: 0.384) does not move it.
    "--set",
    "design.forward_speed=0.382",
]


def _cli(args, **kw):
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        MUJOCO_GL=os.environ.get("MUJOCO_GL", "osmesa"),
        PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "osmesa"),
        PYTHONUNBUFFERED="1",
    )
    return subprocess.run(
        [sys.executable, "-m", "maroesl_jax", *args], cwd=ROOT, env=env, capture_output=True, text=True, **kw
    )


@pytest.fixture(scope="module")
def trot_clip(tmp_path_factory):
    from maroesl_jax.evaluation.demo_clips import write_demo_clips

    out = tmp_path_factory.mktemp("demos")
    try:
        clips = write_demo_clips(out, gaits=("trot",), seconds=3, size=(240, 180))
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"cannot render demo clips here: {e}")
    return Path(clips["trot"]["video"])


@pytest.fixture(scope="module")
def full_run(trot_clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "trot"
    res = _cli(["learn", str(trot_clip), "--out", str(out), *TINY], timeout=1500)
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


@pytest.mark.slow
def test_learn_runs_all_three_phases_and_writes_a_complete_run_dir(full_run):
    out, res = full_run
    line = json.loads(res.stdout.strip().splitlines()[-1])
    assert line["run_dir"] == str(out) and Path(line["policy"]).exists()
    for stage in (
        "analyze",
        "phase1_round0_design",
        "phase1_round0_train",
        "phase1_round0_judge",
        "phase2_round0_design",
        "phase2_round0_iql",
        "phase3_finetune",
        "phase3_pick",
        "final_eval",
        "final_sim2sim",
        "final_sim2sim_menagerie",
    ):
        assert (out / "stages" / f"{stage}.json").exists(), stage
    # The judge compared the fine-tune with the best phase-1 policy; the better one is final.
    summary = json.loads((out / "summary.json").read_text())
    p2 = summary["phase2"][0]  # phase 2's diagnostics, one value per candidate
    assert set(p2["reward_agreement"]) == set(p2["scores"]) and p2["action_spread_ratio"] >= 0.0
    assert p2["picked_by"] == "judge" and p2["best_id"] == max(p2["scores"], key=p2["scores"].get)
    pick = json.loads((out / "stages" / "phase3_pick.json").read_text())
    tuned, start = sorted(pick["scores"], key=lambda i: not i.startswith("finetuned-"))
    tune = json.loads((out / "stages" / "phase3_finetune.json").read_text())
    assert tune["from_phase"] == "phase2" and tune["candidate"] == p2["best_id"]
    # Phase 3 starts from whichever of the IQL pick and the phase-1 best the judge rated higher
    # (design.phase3_start "better", the default; ties: IQL), judged on the same starts.
    first = json.loads((out / "stages" / "phase3_start.json").read_text())
    assert sorted(first["scores"]) == sorted([f"iql-{p2['best_id']}", start])
    from_iql = first["scores"][f"iql-{p2['best_id']}"] >= first["scores"][start]
    want_start = "phase2" if from_iql else "phase1"
    assert first["start_from"] == tune["start_from"] == summary["finetune_start"] == want_start, first
    assert summary["phase3_start_note"] == first["note"]
    from maroesl_jax.iql import policy_std
    from maroesl_jax.ppo import load_policy

    if from_iql:  # from the IQL policy with its std capped at the phase-1 best policy's
        hand = summary["handoff"]
        assert hand["handoff_std"] == "phase1" and len(hand["start_std"]) == 12
        p1_std = policy_std(
            load_policy(str(out / "phase1/round0/policies" / start.removeprefix("phase1-")))[0]
        )
        assert tune["handoff_std"] == "phase1"
        np.testing.assert_allclose(tune["start_std"], np.minimum(tune["iql_std"], p1_std), rtol=1e-5)
        assert np.any(np.less(tune["start_std"], tune["iql_std"]))  # the cap bit (on some joints here)
    else:  # from the phase-1 policy itself: no hand-off of an IQL std
        assert "handoff_std" not in tune and summary["handoff"] == {}
    want = "phase3" if pick["scores"][tuned] >= pick["scores"][start] else "phase1"
    assert pick["final_policy_from"] == summary["final_policy_from"] == want, pick
    assert summary["policy"] == pick["policy"] and Path(pick["policy"]).exists()
    from maroesl_jax.evaluation.export import find_policy_dir  # what `maroesl export/eval RUN_DIR` use

    assert (
        Path(find_policy_dir(str(out)))
        == Path(find_policy_dir(str(out / "final")))
        == out / summary["policy_rel"]
    )
    assert (out / summary["policy_rel"]).resolve() == Path(summary["policy"]).resolve()
    # ... and records the one command and clock it was trained at (export's deploy.json reads it):
    # the speed TINY sets (the clip's own is kept beside it; test_a_set_forward_speed_replaces_the_videos).
    meta = load_policy(str(out / summary["policy_rel"]))[1]
    spec = meta["gait_spec"]
    analysis = json.loads((out / "analysis.json").read_text())
    assert analysis["forward_speed_source"] == "design.forward_speed" and spec["forward_speed"] == 0.382
    assert analysis["forward_speed_from_video"] > 0
    assert (
        spec["forward_speed"]
        == analysis["gait_spec"]["forward_speed"]
        == summary["demo_spec"]["forward_speed"]
    )
    assert (
        meta["env_params"]["command_min"]
        == meta["env_params"]["command_max"]
        == [spec["forward_speed"], 0.0, 0.0]
    )
    assert meta["env_params"]["gait_hz"] == spec["stride_hz"]
    import html as html_lib

    assert html_lib.escape(summary["final_pick_note"]) in (out / "report.html").read_text()
    run = json.loads((out / "run.json").read_text())
    assert len(run["video_sha256"]) == 64 and "jax" in run["versions"]
    for rel in (
        "config.json",
        "analysis.json",
        "frames/grid_motion.png",
        "frames/selection.png",
        "phase1/round0/candidates.json",
        "phase1/round0/compile_status.json",
        "phase1/round0/ranking.json",
        "phase2/round0/ranking.json",
        "phase2/round0/phase2.json",
        "final/eval.json",
        "final/contacts_policy.png",
        "final/contacts_demo.png",
        "summary.json",
        "report.html",
        "events.jsonl",
    ):
        assert (out / rel).exists(), rel
    assert list((out / "phase1/round0/ppo/dataset").glob("part_*.npz")), "phase 1 must collect a dataset"
    assert list((out / "phase1/round0/ppo/checkpoints").iterdir())
    status = json.loads((out / "phase1/round0/compile_status.json").read_text())
    assert len(status) == 2 and all(s["ok"] for s in status)
    for s in status:
        assert (out / "phase1/round0" / f"{s['id']}.py").read_text().strip()
        # Built-in trot candidates are checked on the kinematic references and prefer the trot.
        assert s["reference"]["target"] == "trot" and s["reference"]["prefers"] == "trot", s["reference"]
    final = json.loads((out / "final/eval.json").read_text())
    assert final["episodes"] == 2 and 0 <= final["falls"] <= 2
    # The final policy also ran in CPU MuJoCo (full collisions, randomization): same episode count.
    cpu = json.loads((out / "final/sim2sim.json").read_text())
    assert (
        cpu["simulator"] == "cpu_mujoco" and cpu["episodes"] == 2 and cpu["episode_s"] == pytest.approx(1.0)
    )
    assert {k: summary["sim2sim"][k] for k in cpu} == cpu and line["sim2sim_falls"] == cpu["falls"]
    assert "full collisions" in cpu["protocol"]
    # ... and on MuJoCo Menagerie's Go2 where ../shared holds it (else a note saying where it looked)
    men = json.loads((out / "final/sim2sim_menagerie.json").read_text())
    assert men["simulator"] == "cpu_mujoco_menagerie" and (men.get("episodes") == 2 or "skipped" in men)
    assert {k: summary["sim2sim_menagerie"][k] for k in men} == men
    assert line["sim2sim_menagerie_falls"] == men.get("falls")
    html = (out / "report.html").read_text()
    assert ("CPU MuJoCo, Menagerie Go2" in html) == ("falls" in men)
    for needle in (
        "Candidates per round",
        "Contact pattern",
        "Wall time per phase",
        "phase 1",
        "phase 2",
        "Sim-to-sim: the final policy in CPU MuJoCo",
        "<th>MJX</th><th>CPU MuJoCo</th>",
        "phase 3",
        "data:image/png;base64",
        "trunk height mean / p10 (m)</td><td>0.",
    ):
        assert needle in html, needle
    assert "prefers the trot reference" in html
    # Phase 3 shows where the fine-tune started, its training and the judge's final comparison.
    assert (
        f"phase 3: PPO fine-tune of {tuned.removeprefix('finetuned-')} (the best "
        f"{summary['finetune_from'].replace('phase', 'phase-')} candidate)"
    ) in html
    assert "<th>falls / episodes ended in the iteration" in html and "final pick (judge: offline)" in html
    assert "<h2>Summary</h2>" in html and "nan/nan" not in html and "judge score (0-100)" in html
    if from_iql:
        assert "capped at the phase-1 best policy&#x27;s" in html
    else:
        assert "from the best phase-1 policy: " + html_lib.escape(first["note"]) in html
    assert ("anchor loss" in html) == (run["config"]["finetune"]["anchor"] != "none")
    assert f"<td>{tuned}</td>" in html and f"<td>{start}</td>" in html
    assert f"picked {p2['best_id']} by judge. Reward-judge agreement" in html
    # The live view names each stage, and once a judge has scored, the best candidate so far.
    assert "[maroesl] phase1_round0_train\n" in res.stderr
    assert "[maroesl] phase2_round0_iql | best so far p1r0-" in res.stderr
    # Rerunning a finished run does nothing but report.
    again = _cli(["learn", str(run["video"]), "--out", str(out), *TINY], timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "[resume] phase3_finetune: already done" in again.stderr


def _policy_arrays(policy_dir: Path) -> dict:
    from maroesl_jax.ppo import load_policy

    policy, _ = load_policy(str(policy_dir))
    import jax

    return {
        jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_flatten_with_path(policy)[0]
    }


@pytest.mark.slow
def test_killed_mid_phase1_resumes_and_matches_an_uninterrupted_run(full_run, trot_clip, tmp_path):
    ref_out, _ = full_run
    out = tmp_path / "killed"
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "maroesl_jax", "learn", str(trot_clip), "--out", str(out), *TINY],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    first_ckpt = out / "phase1/round0/ppo/checkpoints/2"

    def checkpoint_logged():  # the `saved` line follows the checkpoint's write
        log = out / "events.jsonl"
        return log.exists() and '"what": "ppo_checkpoint"' in log.read_text()

    deadline = time.time() + 900
    while time.time() < deadline and proc.poll() is None and not checkpoint_logged():
        time.sleep(0.02)  # phase 1 ends soon after its last checkpoint: kill before that
    assert first_ckpt.exists(), "phase 1 never wrote its first checkpoint"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "stages" / "phase1_round0_train.json").exists(), "the kill came too late to test resume"
    design_mtime = (out / "stages" / "phase1_round0_design.json").stat().st_mtime

    res = _cli(["learn", str(trot_clip), "--out", str(out), *TINY], timeout=1500)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[resume] phase1_round0_design: already done" in res.stderr
    assert "resumed from" in res.stderr, "PPO should continue from its checkpoint"
    assert (out / "stages" / "phase1_round0_design.json").stat().st_mtime == design_mtime
    # Same seed, same result as the run that was never interrupted.
    ref = json.loads((ref_out / "summary.json").read_text())
    got = json.loads((out / "summary.json").read_text())
    assert got["candidate"] == ref["candidate"]
    assert "phase1_round0_train" in got["resumed_stages"] and ref["resumed_stages"] == []
    # The killed attempt's time up to its checkpoint counts in the stage's time.
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    start = next(
        e["t"] for e in events if e["event"] == "stage_start" and e["stage"] == "phase1_round0_train"
    )
    saved = next(e["t"] for e in events if e["event"] == "saved" and e["stage"] == "phase1_round0_train")
    train = json.loads((out / "stages" / "phase1_round0_train.json").read_text())
    assert train["wall_s_earlier_attempts"] == pytest.approx(saved - start)
    a = _policy_arrays(Path(ref["policy"]))
    b = _policy_arrays(Path(got["policy"]))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ref_eval = json.loads((ref_out / "final/eval.json").read_text())
    got_eval = json.loads((out / "final/eval.json").read_text())
    for k in ("falls", "mean_forward_speed", "gait_score"):
        assert got_eval[k] == ref_eval[k], k


FINGERPRINT = ROOT / "tests" / "data" / "tiny_learn_fingerprint.json"


def _policy_fingerprint(run_dir: Path) -> dict:
    """{policy dir relative to the run: {array path: [shape, sum, sum of squares]}} for every policy
    the run saved (phase-1 candidates, phase-2 warm starts, the fine-tune), and which one is final."""
    sums = {}
    for manifest in sorted(run_dir.rglob("policy.json")):
        arrays = _policy_arrays(manifest.parent)
        sums[str(manifest.parent.relative_to(run_dir))] = {
            k: [
                list(x.shape),
                float(np.sum(x, dtype=np.float64)),
                float(np.sum(np.square(x, dtype=np.float64))),
            ]
            for k, x in sorted(arrays.items())
        }
    return dict(policies=sums, final=json.loads((run_dir / "summary.json").read_text())["policy_rel"])


@pytest.mark.slow
def test_tiny_learn_trains_the_same_policies_as_the_checked_in_fingerprint(full_run):
    """A refactor of the pipeline keeps every trained array. CPU JAX is deterministic on one
    machine and package set, so the file holds a fingerprint per such environment
    (tests/numerics_env.py). MAROESL_WRITE_FINGERPRINT=1 records this environment's, for a machine
    whose numbers differ with the unchanged code; =moved, for a change that means to train
    differently (it keeps only the new one)."""
    import jax

    out, _ = full_run
    env = numerics_env.environment()
    got = dict(_policy_fingerprint(out), jax=jax.__version__, platform=jax.devices()[0].platform)
    entries = json.loads(FINGERPRINT.read_text())["fingerprints"]
    if os.environ.get("MAROESL_WRITE_FINGERPRINT"):  # "moved": the code means to train differently
        moved = os.environ["MAROESL_WRITE_FINGERPRINT"] == "moved"
        entries = numerics_env.recorded(entries, dict(got, environment=env), moved=moved)
        FINGERPRINT.write_text(json.dumps(dict(fingerprints=entries), indent=1) + "\n")
    want, where = numerics_env.pick(entries, env)
    if (want["jax"], want["platform"]) != (got["jax"], got["platform"]):
        pytest.skip(f"the fingerprint was made with jax {want['jax']} on {want['platform']}")
    assert got["final"] == want["final"], where
    assert got["policies"].keys() == want["policies"].keys(), where
    for rel, arrays in want["policies"].items():
        assert got["policies"][rel] == arrays, f"{rel}: {where}"


# ------------------------------------------------------------------ bad input (no MJX needed)


def test_missing_video_is_a_clear_error(tmp_path):
    res = _cli(["learn", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "run"), "--preset", "tiny"])
    assert res.returncode == 2  # refused before anything ran
    assert "no such file" in res.stderr and "nope.mp4" in res.stderr
    assert "Traceback" not in res.stderr and "kept in" not in res.stderr
    assert not (tmp_path / "run").exists()


def test_the_ppo_programs_are_built_ahead_and_the_stages_load_them(full_run):
    """Phase 1's PPO program compiles in the background from the reward template while the video is
    analysed and the candidates designed, the fine-tune's while phases 1 and 2 run, and each stage
    loads its program from the persistent cache: it compiles nothing of its own."""
    out, _ = full_run
    built = json.loads((out / "precompile.json").read_text())
    records = {}
    for stage in ("phase1_round0_train", "phase3_finetune"):
        assert "error" not in built[stage] and built[stage]["n_compiles"] >= 2, built[stage]
        records[stage] = json.loads((out / "stages" / f"{stage}.json").read_text())["compile"]
    assert records["phase3_finetune"]["cache_misses"] == 0, records
    # Phase 1 also runs small eager ops that no cache keeps (misses); compiling its chunk again
    # would cost about what the build's compile did (where the build compiled: a test cache that
    # an earlier session filled hands the build its programs too).
    build_s = built["phase1_round0_train"]["backend_s"]
    if build_s > 10.0:
        assert records["phase1_round0_train"]["backend_s"] < 0.5 * build_s, (records, built)
    # Phase 2's IQL program, for the dataset padded to phase 1's budget: the stage compiles its
    # relabel programs and small eager ops, not the learners' init and chunk again.
    assert "error" not in built["phase2_round0_iql"] and built["phase2_round0_iql"]["n_compiles"] >= 2
    iql = json.loads((out / "stages" / "phase2_round0_iql.json").read_text())["compile"]
    assert iql["cache_hits"] >= 2, iql
    if built["phase2_round0_iql"]["backend_s"] > 5.0:
        assert iql["backend_s"] < built["phase2_round0_iql"]["backend_s"], (iql, built)


def test_the_evaluation_rollouts_are_built_in_the_background(full_run):
    """The judges' rollout and the final evaluation's depend only on shapes and are built from a
    policy's shapes (that these are the programs that trained and loaded policies then run is
    tests/test_ppo_train.py's; the tiny preset's first bar check comes before the build)."""
    out, _ = full_run
    built = json.loads((out / "precompile.json").read_text())
    for name in ("judge_rollout", "final_rollout"):
        assert "error" not in built[name] and built[name]["wall_s"] > 0, built


def test_a_failed_background_build_is_recorded_and_the_stage_does_not_wait_for_it(tmp_path):
    import concurrent.futures as cf
    import types

    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline import precompile
    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.rundir import RunDir

    cfg = resolve_config("tiny")
    run = types.SimpleNamespace(cfg=cfg, mode="maroesl", rd=RunDir(tmp_path / "run"))
    envs = cf.Future()  # the envs, still being built
    builds = precompile.start(run, GaitSpec.for_gait("trot"), envs)
    assert len(builds.futures) == 3  # phase 1's and phase 3's PPO programs, phase 2's IQL program
    time.sleep(0.3)  # the thread waits for the envs: nothing is built or recorded yet
    assert not any(f.done() for _, f in builds.futures.values())
    assert not (run.rd.root / "precompile.json").exists()
    envs.set_exception(RuntimeError("no envs here"))  # so every build fails
    t0 = time.monotonic()
    precompile.wait(builds, cfg.phase1, cfg.design.phase1_candidates, False)
    # The thread holds the later builds back until phase 1's stage has lowered its programs: the
    # rollouts' builds (which fail at once here) have not run yet.
    time.sleep(0.5)
    assert set(json.loads((run.rd.root / "precompile.json").read_text())) == {"phase1_round0_train"}
    precompile.after_first_chunk(builds, None)(2, {}, None)
    precompile.wait(builds, cfg.finetune, 1, True)
    assert time.monotonic() - t0 < precompile.WAIT_S
    built = json.loads((run.rd.root / "precompile.json").read_text())
    precompile.wait_iql(builds, cfg.iql, cfg.phase1_dataset_rows(), cfg.design.phase2_candidates)
    names = ("phase1_round0_train", "judge_rollout", "final_rollout", "phase2_round0_iql", "phase3_finetune")
    assert all("no envs here" in built[name]["error"] for name in names), built
    precompile.wait(builds, cfg.phase1, 5, False)  # no build for that program: returns at once
    off = types.SimpleNamespace(**dict(vars(run), cfg=dataclasses.replace(cfg, precompile=False)))
    assert precompile.start(off, GaitSpec.for_gait("trot"), envs).futures == {}


def test_a_set_forward_speed_replaces_the_videos(trot_clip, tmp_path):
    import types

    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline.analyze import analyze_video
    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.run import candidate_gait_spec
    from maroesl_jax.pipeline.rundir import RunDir

    def analyze(sets):
        run = types.SimpleNamespace(
            video=trot_clip,
            cfg=resolve_config("tiny", None, sets),
            gait_hint="trot",
            rd=RunDir(tmp_path / str(len(sets))),
        )
        return analyze_video(run), json.loads((run.rd.root / "analysis.json").read_text())

    _, from_video = analyze([])
    stage, analysis = analyze(["design.forward_speed=0.42"])
    assert stage.gait_spec.forward_speed == analysis["gait_spec"]["forward_speed"] == 0.42
    assert analysis["forward_speed_source"] == "design.forward_speed"
    assert analysis["forward_speed_from_video"] == from_video["gait_spec"]["forward_speed"] != 0.42
    # A VLM candidate's own spec does not override it either.
    run = types.SimpleNamespace(cfg=resolve_config("tiny", None, ["design.forward_speed=0.42"]), demo=None)
    cand = types.SimpleNamespace(spec=GaitSpec.for_gait("bound", forward_speed=0.9))
    assert (
        candidate_gait_spec(run, cand).forward_speed == 0.42
        and candidate_gait_spec(run, cand).name == "bound"
    )


def test_corrupt_video_is_a_clear_error(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + os.urandom(4000))
    res = _cli(["learn", str(bad), "--out", str(tmp_path / "run"), "--preset", "tiny"])
    assert res.returncode != 0
    assert "broken.mp4" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("hint", [[], ["--gait", "trot"]], ids=["no_hint", "gait_hint"])
def test_video_without_motion_is_refused(tmp_path, hint):
    """With --gait the builds start before the analysis, so the refusal comes while a build thread
    is inside XLA: the process still exits 1 with its message (not rc -6 at Python's shutdown)."""
    import cv2

    path = tmp_path / "still.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 120))
    frame = np.zeros((120, 160, 3), np.uint8)
    cv2.rectangle(frame, (40, 40), (120, 90), (200, 180, 40), -1)
    for _ in range(120):
        writer.write(frame)
    writer.release()
    res = _cli(["learn", str(path), "--out", str(tmp_path / "run"), "--preset", "tiny", *hint])
    assert res.returncode == 1, res.stderr[-2000:]
    assert "no motion" in res.stderr and "Traceback" not in res.stderr
    assert (tmp_path / "run" / "run.json").exists()  # what was done is kept


def test_a_clip_without_a_gait_is_refused_before_training(tmp_path):
    from video_fixtures import moving_square_frames, write_frames

    path = write_frames(tmp_path / "slide.avi", moving_square_frames(90), fps=30)
    res = _cli(["learn", str(path), "--out", str(tmp_path / "run"), "--preset", "tiny"])
    assert res.returncode == 2, res.stderr[-2000:]
    err = res.stderr
    assert "nothing was trained" in err and "--gait GAIT" in err and "--designer vlm" in err, err[-2000:]
    assert "Traceback" not in err
    assert not list((tmp_path / "run" / "stages").glob("*.json"))  # no stage finished
    assert (tmp_path / "run" / "analysis.json").exists()  # what the analysis read is kept


def test_unknown_setting_is_a_clear_error(tmp_path):
    res = _cli(
        ["learn", "x.mp4", "--out", str(tmp_path / "run"), "--preset", "tiny", "--set", "phase1.nume=3"]
    )
    assert res.returncode == 2
    assert "unknown key config.phase1.nume" in res.stderr and "num_envs" in res.stderr


def test_a_fraction_for_an_integer_setting_is_refused_up_front(tmp_path):
    res = _cli(
        ["learn", "x.mp4", "--out", str(tmp_path / "run"), "--preset", "tiny", "--set", "phase1.num_envs=2.5"]
    )
    assert res.returncode == 2, res.stderr[-2000:]
    assert (
        "config.phase1.num_envs: expected an integer, got 2.5" in res.stderr and "Traceback" not in res.stderr
    )
    assert not (tmp_path / "run").exists()
    from maroesl_jax.pipeline.config import resolve_config

    assert resolve_config("tiny", sets=["phase1.num_envs=1e1"]).phase1.num_envs == 10  # JSON's 1e1 is whole
    for bad in ("phase1.devices=1.5", "iql.batch_size=true"):
        with pytest.raises(ValueError, match="expected an integer"):
            resolve_config("tiny", sets=[bad])


def test_a_run_dir_that_never_trained_takes_new_settings(trot_clip, tmp_path):
    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.run_record import init_run_dir
    from maroesl_jax.pipeline.rundir import RunDir, RunDirError

    rd = RunDir(tmp_path / "run")
    first, second = (resolve_config("tiny", sets=[f"phase1.num_envs={n}"]) for n in (4, 8))
    init_run_dir(rd, trot_clip, first, "maroesl", None, "")
    rd.run_stage("analyze", lambda: {}, log=lambda m: None)
    rd.run_stage("phase1_round0_design", lambda: {}, log=lambda m: None)
    init_run_dir(rd, trot_clip, second, "maroesl", None, "")  # crashed in training: not pinned
    assert rd.read_json("run.json")["config"]["phase1"]["num_envs"] == 8
    assert not rd.stage_done("analyze")  # redone under the new settings
    rd.saved("ppo_checkpoint", iteration=2)  # trained work exists now: the settings are pinned
    with pytest.raises(RunDirError, match="phase1.num_envs: 8 -> 4") as refused:
        init_run_dir(rd, trot_clip, first, "maroesl", None, "")
    # The advice for settings that changed under the run (a preset's new defaults) resumes it.
    assert f"--config {rd.root / 'config.json'}" in str(refused.value)
    init_run_dir(
        rd, trot_clip, resolve_config("tiny", config_file=str(rd.root / "config.json")), "maroesl", None, ""
    )


def test_a_setting_of_the_wrong_type_names_the_setting():
    from maroesl_jax.pipeline.config import resolve_config

    with pytest.raises(ValueError, match=r"config\.finetune\.num_envs: expected an integer, got 'abc'"):
        resolve_config("tiny", sets=["finetune.num_envs=abc"])
    with pytest.raises(ValueError, match=r"config\.iql\.expectile: expected a number, got 'high'"):
        resolve_config("tiny", sets=["iql.expectile=high"])


class _BadDesigner:
    def propose(self, ctx, k):
        from maroesl_jax.roles import CandidateReward

        return [
            CandidateReward(id=f"c{i}", source="import os\ndef compute_reward(s):\n    return 0, {}\n")
            for i in range(k)
        ]


def test_every_candidate_failing_to_compile_stops_with_the_errors_kept(tmp_path):
    import types

    from maroesl_jax.pipeline.candidates import propose
    from maroesl_jax.pipeline.run import PipelineError
    from maroesl_jax.pipeline.rundir import RunDir

    run = types.SimpleNamespace(designer=_BadDesigner(), ctx=None, rd=RunDir(tmp_path))
    with pytest.raises(PipelineError, match="every candidate of phase1 round 0 failed") as e:
        propose(run, "phase1", 0, 3)
    assert "import" in str(e.value)
    status = json.loads((tmp_path / "phase1/round0/compile_status.json").read_text())
    assert len(status) == 3 and not any(s["ok"] for s in status)
    assert (tmp_path / "phase1/round0/p1r0-c0.py").read_text().startswith("import os")


def test_all_candidates_nan_or_fallen_give_clear_errors(tmp_path):
    from maroesl_jax.pipeline.judging import Judgement, check_falls
    from maroesl_jax.pipeline.phases import check_training
    from maroesl_jax.pipeline.run import PipelineError

    check_training("phase1", [{"candidate": 0}], 2, tmp_path)  # one of two stopped: the run goes on
    with pytest.raises(PipelineError, match="NaN/inf for every candidate"):
        check_training("phase1", [{"candidate": 0}, {"candidate": 1}], 2, tmp_path / "ckpt")

    def judged(fell):
        return Judgement(best_id="a", best_score=1.0, scores={"a": 1.0}, fell_everywhere=fell, evals={})

    check_falls(judged(False), "phase-1 round 0", tmp_path, tmp_path)
    with pytest.raises(PipelineError, match="fell in every evaluation episode"):
        check_falls(judged(True), "phase-1 round 0", tmp_path / "policies", tmp_path / "a.json")


def test_full_disk_names_the_problem_and_the_way_forward(tmp_path, monkeypatch):
    from maroesl_jax.pipeline import rundir

    def no_space(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_space)
    rd = rundir.RunDir(tmp_path)
    with pytest.raises(rundir.RunDirError, match="disk is full.*rerun the same command"):
        rd.write_json("x.json", {"a": 1})
    assert not (tmp_path / "x.json").exists()
    assert not [p for p in tmp_path.rglob("*") if p.is_file()], "no half-written temp file is left behind"


def test_out_of_memory_names_the_problem_and_the_settings_to_lower(tmp_path, monkeypatch, capsys):
    from maroesl_jax import cli
    from maroesl_jax.pipeline import learn as L

    def learn_failing_with(message):
        def fail(*a, **k):
            raise RuntimeError(message)

        monkeypatch.setattr(L, "learn", fail)
        code = cli.main(
            ["learn", str(tmp_path / "x.mp4"), "--out", str(tmp_path / "run"), "--preset", "tiny"]
        )
        return code, capsys.readouterr().err

    code, err = learn_failing_with(
        "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 12.50GiB.\nmore detail"
    )
    assert code == 1
    assert "ran out of memory (RESOURCE_EXHAUSTED: Out of memory while trying to allocate 12.50GiB.)" in err
    assert "phase1.num_envs=" in err and "new --out" in err and "more detail" not in err
    code, err = learn_failing_with("INTERNAL: CUDA_ERROR_OUT_OF_MEMORY")
    assert code == 1 and "ran out of memory (INTERNAL: CUDA_ERROR_OUT_OF_MEMORY)" in err
    code, err = learn_failing_with("checkpoint does not fit")  # another runtime error: said as it is
    assert code == 1 and "error: checkpoint does not fit" in err and "out of memory" not in err


def test_a_failing_sim2sim_check_is_recorded_and_the_run_can_finish(tmp_path):
    import types

    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.cpu_checks import final_sim2sim
    from maroesl_jax.pipeline.report import render_report
    from maroesl_jax.pipeline.rundir import RunDir

    run = types.SimpleNamespace(cfg=resolve_config("tiny"), rd=RunDir(tmp_path))
    out = final_sim2sim(run, tmp_path / "no_policy_here", cand=None)
    assert out["simulator"] == "cpu_mujoco" and "no_policy_here" in out["error"]
    assert json.loads((tmp_path / "final/sim2sim.json").read_text()) == out
    assert "the sim-to-sim check failed" in render_report(tmp_path)


def test_final_sim2sim_on_menagerie_beside_ours_or_skipped_saying_where(tmp_path, monkeypatch):
    """learn's final check also runs on MuJoCo Menagerie's Go2 and the report shows it beside ours."""
    import types

    import jax

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.evaluation import cpu_models
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.cpu_checks import final_sim2sim
    from maroesl_jax.pipeline.report import render_report
    from maroesl_jax.pipeline.rundir import RunDir
    from maroesl_jax.ppo.checkpoint import save_policy
    from maroesl_jax.ppo.networks import NetworkConfig, make_policy

    try:
        cpu_models.menagerie_path()
    except cpu_models.ModelNotFoundError as e:
        pytest.skip(str(e))
    pol = make_policy(
        NetworkConfig(actor_hidden=(16,), critic_hidden=(8,)), jax.random.PRNGKey(0), go2.OBS_SIZE, 12
    )
    save_policy(str(tmp_path / "pol"), pol)
    cfg = dataclasses.replace(resolve_config("tiny"), final_episodes=1, final_episode_s=1.0)
    run = types.SimpleNamespace(
        cfg=cfg,
        rd=RunDir(tmp_path / "run"),
        env=types.SimpleNamespace(params=EnvParams()),
        demo=types.SimpleNamespace(spec=GaitSpec.for_gait("trot")),
    )
    cand = types.SimpleNamespace(spec=None)
    ours = final_sim2sim(run, tmp_path / "pol", cand)
    men = final_sim2sim(run, tmp_path / "pol", cand, "menagerie")
    assert (
        men["simulator"] == "cpu_mujoco_menagerie" and men["episodes"] == 1 and "Menagerie" in men["protocol"]
    )
    assert json.loads((tmp_path / "run/final/sim2sim_menagerie.json").read_text()) == men
    page = render_report(tmp_path / "run")
    assert "<th>CPU MuJoCo</th><th>CPU MuJoCo, Menagerie Go2</th>" in page
    assert f"<td>{ours['falls']}</td><td>{men['falls']}</td>" in page
    monkeypatch.setenv(cpu_models.MENAGERIE_ENV, str(tmp_path / "nowhere"))
    out = final_sim2sim(run, tmp_path / "pol", cand, "menagerie")
    assert str(tmp_path / "nowhere") in out["skipped"] and "falls" not in out
    page = render_report(tmp_path / "run")
    assert "not run on MuJoCo Menagerie" in page and "Menagerie Go2</th>" not in page


def test_cpu_checks_started_beside_the_mjx_evaluation_record_what_the_stage_alone_does(tmp_path, monkeypatch):
    """`cpu_checks.start` runs a default-size check in the background (here in two worker
    processes); its stage then only collects it, and the record equals a check run in the stage."""
    import concurrent.futures
    import types

    import jax

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.evaluation import sim2sim
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline import cpu_checks
    from maroesl_jax.pipeline.config import resolve_config
    from maroesl_jax.pipeline.rundir import RunDir
    from maroesl_jax.ppo.checkpoint import save_policy
    from maroesl_jax.ppo.networks import NetworkConfig, make_policy

    pol = make_policy(
        NetworkConfig(actor_hidden=(16,), critic_hidden=(8,)), jax.random.PRNGKey(0), go2.OBS_SIZE, 12
    )
    save_policy(str(tmp_path / "pol"), pol)
    cfg = dataclasses.replace(resolve_config("tiny"), final_episodes=2, final_episode_s=10.0)

    def fake_run(name):
        return types.SimpleNamespace(
            cfg=cfg,
            rd=RunDir(tmp_path / name),
            env=types.SimpleNamespace(params=EnvParams()),
            demo=types.SimpleNamespace(spec=GaitSpec.for_gait("trot")),
        )

    cand = types.SimpleNamespace(spec=None)
    monkeypatch.setattr(sim2sim, "usable_cores", lambda: 5)  # two workers per check, on any host
    background = fake_run("background")
    assert cpu_checks.check_config(background, "ours").workers == 2
    started = cpu_checks.start(background, tmp_path / "pol", cand)
    assert set(started) == {"ours", "menagerie"}
    got = cpu_checks.final_sim2sim(background, tmp_path / "pol", cand, "ours", started["ours"])
    concurrent.futures.wait([started["menagerie"]])  # done (or skipped) before the tmp dir goes
    monkeypatch.setattr(sim2sim, "usable_cores", lambda: 1)  # the same check in its stage, one process
    alone_run = fake_run("alone")
    assert cpu_checks.check_config(alone_run, "ours").workers == 1
    alone = cpu_checks.final_sim2sim(alone_run, tmp_path / "pol", cand, "ours")
    assert got.pop("background_wall_s") > 0 and "background_wall_s" not in alone
    assert got == alone and got["episodes"] == 2
    small = dataclasses.replace(cfg, final_episodes=2, final_episode_s=1.0)
    assert (
        cpu_checks.start(types.SimpleNamespace(cfg=small, rd=RunDir(tmp_path / "small")), tmp_path, cand)
        == {}
    )


def test_phase2_pick_by_judge_or_by_reward_judge_agreement():
    from maroesl_jax.pipeline.config import preset
    from maroesl_jax.pipeline.phase2 import pick_round_best

    scores = {"a": 90.0, "b": 80.0, "c": 85.0}
    assert pick_round_best("judge", "a", scores, {"a": 0.1, "b": 0.9, "c": 0.5}) == ("a", "judge")
    assert pick_round_best("agreement", "a", scores, {"a": 0.1, "b": 0.9, "c": 0.5})[0] == "b"
    assert (
        pick_round_best("agreement", "a", scores, {"a": 0.5, "b": 0.5, "c": None})[0] == "a"
    )  # tie: judge's score
    best, why = pick_round_best("agreement", "a", scores, {"a": None, "b": None, "c": None})
    assert best == "a" and "could not be measured" in why
    with pytest.raises(ValueError, match="phase2_pick"):
        dataclasses.replace(
            preset("tiny"), design=dataclasses.replace(preset("tiny").design, phase2_pick="vote")
        )


def test_stage_markers_make_reruns_skip_finished_work(tmp_path):
    from maroesl_jax.pipeline.rundir import RunDir

    calls = []
    rd = RunDir(tmp_path)
    assert rd.run_stage("a", lambda: calls.append(1) or {"x": 1}, log=lambda m: None)["x"] == 1
    assert rd.run_stage("a", lambda: calls.append(2) or {"x": 2}, log=lambda m: None)["x"] == 1
    assert calls == [1]

    def boom():
        raise RuntimeError("crash")

    with pytest.raises(RuntimeError):
        rd.run_stage("b", boom)
    assert not rd.stage_done("b")

    # A killed attempt's time up to its last saved work counts in the resumed stage; after it, not.
    def killed_after_saving():
        time.sleep(0.3)
        rd.saved("checkpoint", iteration=1)
        time.sleep(0.3)  # lost work: redone (and counted) by the next attempt
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        rd.run_stage("c", killed_after_saving)
    done = rd.run_stage("c", lambda: time.sleep(0.1) or {}, log=lambda m: None)
    assert 0.3 <= done["wall_s_earlier_attempts"] < 0.5
    assert 0.4 <= done["wall_s"] < 0.7 and rd.stage_times()["c"] == done["wall_s"]
    assert "wall_s_earlier_attempts" not in rd.stage_result("a")


@pytest.mark.slow
def test_paper_comparison_tables_from_run_summaries(full_run, tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    import paper_comparison

    out, _ = full_run
    ours = json.loads((out / "summary.json").read_text())
    assert (
        ours["mode"] == "maroesl"
        and Path(ours["video"]).stem == "trot"
        and ours["demo_spec"]["name"] == "trot"
    )
    assert ours["resumed_stages"] == []  # this run was never interrupted
    sds = dict(
        ours,
        mode="sds",
        stage_times={k: 2.0 * v for k, v in ours["stage_times"].items()},
        resumed_stages=["sds_round0_train"],
    )
    sds_path = tmp_path / "sds_summary.json"
    sds_path.write_text(json.dumps(sds))
    assert (
        paper_comparison.main(
            [
                "--out",
                str(tmp_path / "cmp"),
                "--summary",
                str(out / "summary.json"),
                "--summary",
                str(sds_path),
                "--table-only",
            ]
        )
        == 0
    )
    text = (tmp_path / "cmp" / "table2.md").read_text()
    minutes = sum(ours["stage_times"].values()) / 60
    row = next(line for line in text.splitlines() if line.startswith("| trot | "))
    learning = sum(v for k, v in ours["stage_times"].items() if not k.startswith("final")) / 60
    assert learning < minutes  # the final evaluation and the sim-to-sim check are left out
    assert (
        f"| {minutes:.2f} | {2 * minutes:.2f} | 50 % | {learning:.2f} | {2 * learning:.2f} | 50 % |" in row
    ), row
    gait = ours["final"]["gait"]["majority_class"]
    assert (
        f"| trot | maroesl | trot | {gait} | {ours['final']['falls']} / {ours['final']['episodes']} |" in text
    )
    cpu = ours["sim2sim"]
    assert f"| {cpu['falls']} / {cpu.get('majority_class') or '?'} | {ours['final_policy_from']} |" in text
    assert "- trot / sds: sds_round0_train" in text
    with pytest.raises(SystemExit, match="no clips"):
        paper_comparison.main(["--out", str(tmp_path / "none")])
    # A phase-3 variant's copy (<method>__<tag>) beside the run is not the run.
    cmp2 = tmp_path / "cmp2" / "trot"
    for d, times in (("maroesl", ours["stage_times"]), ("maroesl__long", {"phase3_finetune": 3600.0})):
        (cmp2 / d).mkdir(parents=True)
        (cmp2 / d / "summary.json").write_text(json.dumps(dict(ours, stage_times=times)))
    paper_comparison.main(["--out", str(tmp_path / "cmp2"), "--table-only"])
    row = next(
        line
        for line in (tmp_path / "cmp2" / "table2.md").read_text().splitlines()
        if line.startswith("| trot | ")
    )
    assert f"| {minutes:.2f} | - |" in row and "60.00" not in row, row
    found = str(cmp2 / "maroesl" / "summary.json")  # naming a file the folder holds anyway is no duplicate
    assert paper_comparison.main(["--out", str(tmp_path / "cmp2"), "--table-only", "--summary", found]) == 0
    with pytest.raises(SystemExit, match="both MA-ROESL"):
        paper_comparison.main(
            ["--out", str(tmp_path / "cmp2"), "--table-only", "--summary", str(out / "summary.json")]
        )


def test_a_changed_setting_on_a_run_dir_is_refused_by_name(full_run, trot_clip):
    out, _ = full_run
    res = _cli(["learn", str(trot_clip), "--out", str(out), *TINY, "--set", "phase1.learning_rate=0.00123"])
    assert res.returncode == 1, res.stderr[-2000:]
    assert "phase1.learning_rate: " in res.stderr and "-> 0.00123" in res.stderr and "new --out" in res.stderr
    assert "rerun the same command" not in res.stderr and "Traceback" not in res.stderr


def test_eval_with_an_unknown_gait_is_a_clear_error(full_run, capsys):
    from maroesl_jax.cli import main

    out, _ = full_run
    assert main(["eval", str(out), "--gait", "gallop"]) == 2  # the run dir stands for its final policy
    assert "error: --gait: unknown gait 'gallop'; known gaits:" in capsys.readouterr().err


def test_paper_comparison_goes_on_past_a_bad_clip(tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    import paper_comparison

    demos = tmp_path / "demos"
    demos.mkdir()
    for name in ("a", "b"):
        (demos / f"{name}.mp4").write_bytes(os.urandom(4096))
    assert (
        paper_comparison.main(
            ["--demos", str(demos), "--out", str(tmp_path / "cmp"), "--only", "maroesl", "--preset", "tiny"]
        )
        == 1
    )
    text = (tmp_path / "cmp" / "table2.md").read_text()
    assert "- a / maroesl: " in text and "- b / maroesl: " in text, text


def test_paper_comparison_round_costs():
    sys.path.insert(0, str(ROOT / "experiments"))
    import paper_comparison

    sds = dict(
        mode="sds",
        stage_times=dict(
            analyze=6.0,
            sds_round0_design=12.0,
            sds_round0_train=120.0,
            sds_round0_judge=6.0,
            sds_round1_design=6.0,
            sds_round1_train=144.0,
            sds_round10_train=90.0,
            final_eval=30.0,
        ),
    )
    ours = dict(
        mode="maroesl",
        stage_times=dict(
            phase1_round0_train=120.0,
            phase2_round0_design=6.0,
            phase2_round0_iql=90.0,
            phase2_round1_iql=48.0,
            phase3_finetune=60.0,
        ),
    )
    want = {"sds round0": 2.3, "sds round1": 2.5, "sds round10": 1.5}
    assert paper_comparison.round_minutes(sds) == pytest.approx(want)
    table = paper_comparison.round_cost_table({("trot", "sds"): sds, ("trot", "maroesl"): ours})
    assert "| trot | sds | sds round0 2.30, sds round1 2.50, sds round10 1.50 | 2.00 |" in table
    assert "| trot | maroesl | phase1 round0 2.00, phase2 round0 1.60, phase2 round1 0.80 | 0.80 |" in table


@pytest.mark.slow
def test_phase3_variant_redoes_only_the_fine_tune_and_leaves_the_run_alone(full_run):
    out, _ = full_run
    before = {p: p.read_bytes() for p in (out / "summary.json", out / "events.jsonl", out / "run.json")}
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    script = str(ROOT / "experiments" / "phase3_variants.py")
    refused = subprocess.run(
        [sys.executable, script, str(out), "--variant", "x", "phase1.num_envs=4"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert (
        refused.returncode != 0 and "only finetune.*, handoff_std and design.phase3_start" in refused.stderr
    )
    res = subprocess.run(
        [
            sys.executable,
            script,
            str(out),
            "--variant",
            "long",
            "finetune.num_iterations=4",
            "handoff_std=iql",
            "design.phase3_start=iql",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    base, long = (json.loads(line) for line in res.stdout.splitlines() if line.startswith("{"))
    variant = out.parent / f"{out.name}__long"
    assert base["variant"] == "base" and long["variant"] == "long" and long["run_dir"] == str(variant)
    assert base["last_iteration"]["iteration"] == 2 and long["last_iteration"]["iteration"] == 4
    # Phases 1 and 2 were reused, not redone; phase 3 and the final evaluation ran again.
    assert "[resume] phase1_round0_train: already done" in res.stderr
    assert "[resume] phase2_round0_iql: already done" in res.stderr
    assert "[resume] phase3_finetune" not in res.stderr
    assert "[resume] final_sim2sim" not in res.stderr and (variant / "final" / "sim2sim.json").exists()
    stage = json.loads((out / "stages" / "phase1_round0_train.json").read_text())
    assert json.loads((variant / "stages" / "phase1_round0_train.json").read_text()) == stage
    assert json.loads((variant / "run.json").read_text())["config"]["finetune"]["num_iterations"] == 4
    tune = json.loads((variant / "stages" / "phase3_finetune.json").read_text())
    assert tune["handoff_std"] == "iql" and tune["start_std"] == tune["iql_std"]
    pick = json.loads((variant / "stages" / "phase3_pick.json").read_text())
    assert long["kept"] == pick["final_policy_from"] and long["phase1_score"] == base["phase1_score"]
    # Only what the variant ran counts as its own: nothing of it was resumed.
    assert json.loads((variant / "summary.json").read_text())["resumed_stages"] == []
    assert (variant / "report.html").exists()
    # The original run is untouched (its appended event log included).
    assert all(p.read_bytes() == b for p, b in before.items())


@pytest.mark.slow
def test_phase3_variant_links_only_write_once_files(full_run, monkeypatch, tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    import phase3_variants

    out, _ = full_run
    monkeypatch.setattr(phase3_variants, "LINK_MIN_BYTES", 0)  # the tiny run has no large file
    run = tmp_path / "run"
    phase3_variants.shutil.copytree(out, run)
    dst, cfg = phase3_variants.make_variant(run, "t", ["finetune.num_iterations=6"])
    assert (
        cfg.finetune.num_iterations == 6
        and not (dst / "phase3").exists()
        and not (dst / "summary.json").exists()
    )
    linked = [
        p
        for p in run.rglob("*")
        if p.is_file()
        and (dst / p.relative_to(run)).exists()
        and os.path.samefile(p, dst / p.relative_to(run))
    ]
    assert linked and all(p.suffix == ".npz" or "checkpoints" in p.relative_to(run).parts for p in linked), (
        linked
    )
    assert os.stat(dst / "events.jsonl").st_nlink == 1 and os.stat(dst / "run.json").st_nlink == 1
    events = [json.loads(line) for line in (dst / "events.jsonl").read_text().splitlines()]
    assert events and not any(
        e.get("event") == "done" or str(e.get("stage", "")).startswith("phase3") for e in events
    )
    with pytest.raises(SystemExit, match="only finetune"):
        phase3_variants.make_variant(run, "u", ["design.final_guard=false"])
    with pytest.raises(SystemExit, match="other settings"):
        phase3_variants.make_variant(run, "t", ["finetune.num_iterations=8"])
    # A run recorded before handoff_std existed handed IQL's own std over: its variants keep that.
    record = json.loads((run / "run.json").read_text())
    del record["config"]["handoff_std"]
    (run / "run.json").write_text(json.dumps(record))
    assert phase3_variants.make_variant(run, "old", [])[1].handoff_std == "iql"
    assert phase3_variants.make_variant(run, "old2", ["handoff_std=phase1"])[1].handoff_std == "phase1"


@pytest.mark.slow
def test_handoff_noise_experiment_on_a_learn_warm_start(full_run, capsys):
    sys.path.insert(0, str(ROOT / "experiments"))
    import handoff_noise

    out, _ = full_run
    warm = next((out / "phase2" / "round0" / "warm").iterdir())
    assert handoff_noise.main([str(warm), "--envs", "2", "--seconds", "0.5", "--caps", "0.05"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["gait"] == "trot" and len(res["iql_std"]) == 12
    assert res["env_overrides"] == {"episode_length": 50} and res["env_from"] == str(
        out / "run.json"
    )  # tiny's env
    assert res["std capped at 0.05"]["mean_std"] == pytest.approx(
        np.mean(np.minimum(res["iql_std"], 0.05)), abs=1e-3
    )
    assert res["std as IQL fit it"]["mean_std"] == pytest.approx(np.mean(res["iql_std"]), abs=1e-3)
    assert all(res[k]["episodes"] == 2 for k in ("mean action", "std as IQL fit it", "std capped at 0.05"))
    assert res["std as IQL fit it"]["forward_speed"] != res["mean action"]["forward_speed"]  # it did sample


def test_run_dirs_of_earlier_versions_stay_resumable():
    from maroesl_jax.pipeline.config import config_to_dict, resolve_config
    from maroesl_jax.pipeline.run_record import config_differences

    new = config_to_dict(resolve_config("tiny", None, []))
    old = json.loads(json.dumps(new))
    del old["design"]["final_guard"], old["handoff_std"]  # settings added later
    assert config_differences(old, new, new) == []
    # ... but one of them asked of such a run is refused, not silently ignored.
    asked = config_to_dict(resolve_config("tiny", None, ["design.final_guard=false"]))
    assert config_differences(old, asked, new) == [
        "design.final_guard: (not set when the run started) -> False"
    ]
    # An env override added on a rerun is a difference too (env is a free dict).
    kp = config_to_dict(resolve_config("tiny", None, ["env.kp=45"]))
    assert config_differences(new, kp, new) == ["env.kp: (not set when the run started) -> 45"]
    n = new["design"]["phase2_rounds"]
    old["design"]["phase2_rounds"] = n + 1
    old["phase1"]["gone"] = 3
    # The refusal names what changed, so the user can tell a typo from an intended change.
    assert sorted(config_differences(old, new, new)) == [
        f"design.phase2_rounds: {n + 1} -> {n}",
        "phase1.gone: 3 -> (no longer a setting)",
    ]


@pytest.mark.slow
def test_the_report_of_a_tiny_run_renders_in_a_browser(full_run, tmp_path):
    import report_browser

    browser = report_browser.chromium()
    if browser is None:
        pytest.skip("no chromium on this machine (the Debian package `chromium`; .ci/run installs it)")
    out, _ = full_run
    found = report_browser.inspect(browser, out / "report.html", tmp_path)
    assert found["images"] >= 5 and found["broken"] == [], found
    assert found["errors"] == [], found
    assert found["sections"][:3] == ["Summary", "Video analysis and frame selection", "Candidates per round"]
    assert {"Final policy", "Wall time per phase (minutes)"} <= set(found["sections"])
    png = report_browser.screenshot(browser, out / "report.html", tmp_path / "report.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_judge_noise_judges_the_picks_two_policies_once_per_seed(full_run):
    sys.path.insert(0, str(ROOT / "experiments"))
    import judge_noise

    out, _ = full_run
    pick = json.loads((out / "stages" / "phase3_pick.json").read_text())
    dirs = judge_noise.pick_policies(out)
    assert sorted(dirs) == sorted(pick["scores"]) and all((d / "policy.json").exists() for d in dirs.values())
    scores = judge_noise.judge_seeds(out, 2)
    assert sorted(scores) == sorted(pick["scores"]) and all(len(v) == 2 for v in scores.values())
    # The seed draws the episodes' starts (joint angles, base velocity, gait phase): they differ.
    assert any(v[0] != v[1] for v in scores.values()), scores
    lines = judge_noise.summarize(scores)
    means = [ln["mean"] for ln in lines[:2]]
    assert lines[-1]["gap"] == pytest.approx(abs(means[0] - means[1]), abs=2e-3)
    assert lines[-1]["higher"] == lines[int(np.argmax(means))]["policy"]
    assert lines[-1]["noise_std"] == max(ln["std"] for ln in lines[:2])


@pytest.mark.slow
def test_iql_actors_can_start_as_the_phase1_best(full_run, trot_clip, tmp_path):
    ref, _ = full_run
    out = tmp_path / "warm_actor"
    res = _cli(["learn", str(trot_clip), "--out", str(out), *TINY, "--set", "iql.actor_init=phase1"])
    assert res.returncode == 0, res.stderr[-3000:]
    judged = json.loads((out / "stages" / "phase1_round0_judge.json").read_text())
    p2 = json.loads((out / "stages" / "phase2_round0_iql.json").read_text())
    assert p2["actor_start"] == str(out / "phase1" / "round0" / "policies" / judged["best_id"])
    # Phase 1 is the same run as the reference's; phase 2's policies are not.
    assert judged["scores"] == json.loads((ref / "stages" / "phase1_round0_judge.json").read_text())["scores"]
    assert json.loads((ref / "stages" / "phase2_round0_iql.json").read_text())["actor_start"] == "scratch"
