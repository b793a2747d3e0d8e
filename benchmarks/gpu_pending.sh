#!/usr/bin/env bash
# GPU runs for the issues (the ones still owed and reruns of measured ones), one step per device call (each < 10 minutes).
#   bash benchmarks/gpu_pending.sh STEP      (on the GPU machine, from the repo root; carry .whl)
# Outputs go to $OUT (the device tool's folder) or ./runs/gpu. runs/ lives on the GPU machine only
# while it stays warm (about 30 s after a call): resume a `learn-*` step, or run `sim2sim-*` after
# `gaits`, with the next call right away, or carry $OUT/gait_policies.tgz back in and untar it first.
# Carry [".whl"] always, and [".whl", ".gl"] for the steps that render (demos, learn-*, sds-*).
# ../shared does not travel: for learn's sim-to-sim on MuJoCo Menagerie's Go2, copy
# ../shared/reference/menagerie_go2 to .ref/menagerie_go2 (an ignored folder: add /.ref/ to
# .git/info/exclude) and carry ".ref" too.
set -uo pipefail
source benchmarks/gpu_setup.sh >/dev/null || exit 1
[ -d .ref/menagerie_go2 ] && export MAROESL_MENAGERIE_GO2="$PWD/.ref/menagerie_go2"
OUTDIR="${OUT:-runs/gpu}"; mkdir -p "$OUTDIR"
# The population of the `gaits` step. A member LABEL=GAIT with LABEL=FILE in REWARDS trains GAIT's
# clock and command under the reward in FILE (e.g. pronk_tall=pronk and
# REWARDS=pronk_tall=benchmarks/rewards/pronk_tall_height.py).
GAITS="${GAITS:-trot,bound,pronk,pace}"
REWARDS="${REWARDS:-}"
# Rendering (demo clips, judge grids, the final video) needs EGL: carry .gl (device README) too.
use_egl() {
  [ -d .gl ] || { echo "no .gl folder carried: rendering will be skipped"; return 0; }
  for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
  export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
  v=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json; [ -f "$v" ] && export __EGL_VENDOR_LIBRARY_FILENAMES="$v"
}
step="${1:?step: gaits | throughput | compile-flags | iql-cost | ranking[-offline|-online|-beta|-mix|-warm] | finetune | demos | learn-GAIT | phase3-GAIT | sds-GAIT | sim2sim-GAIT | final-eval-cost | dataset-read | determinism}"
case "$step" in
  gaits)            # issues 4 + 9: trot/bound/pronk/pace as one population, then sim-to-sim of each
    # GAITS / MINUTES override the population and its training budget (for a short device window).
    reward_args=(); for r in ${REWARDS//,/ }; do [[ ",$GAITS," =~ ,${r%%=*}[=,] ]] && reward_args+=(--reward "$r"); done
    timeout 440 python3 benchmarks/ppo_gait.py --gait "$GAITS" "${reward_args[@]}" --iterations 700 \
      --max-minutes "${MINUTES:-4.5}" \
      --run-dir runs/gaits | tee "$OUTDIR/ppo_gait.jsonl"
    # Policies first, so a call cut short by the device budget still brings them back; keypoint DTW
    # per clip vs every gait's rollout runs on a CPU afterwards (needs the demo clips):
    #   tar xzf gait_policies.tgz && python experiments/dtw_gait_matrix.py --demos demos
    tar czf "$OUTDIR/gait_policies.tgz" runs/gaits/policy_* runs/gaits/metrics
    for m in ${GAITS//,/ }; do   # CPU MuJoCo side on the host's cores, all at once
      g="${m%%=*}"
      [ -d "runs/gaits/policy_$g" ] && timeout 120 python3 experiments/sim_to_sim.py "runs/gaits/policy_$g" \
        > "$OUTDIR/sim2sim_$g.json" 2>> "$OUTDIR/sim2sim.err" &
    done
    wait ;;
  throughput)       # issue 4: PPO vs env-only at 8192 envs, and K=4 in one program vs K=1 (sequential)
    # Cold compiles take minutes here (session 4: nothing printed within 140 s); each part prints its
    # JSON line as soon as it is measured, so a cut-off run keeps what it got.
    timeout 270 python3 benchmarks/ppo_throughput.py --num-envs 8192 | tee "$OUTDIR/ppo_throughput.jsonl"
    timeout 300 python3 benchmarks/ppo_throughput.py --num-envs 4096 --candidates 4 --compare-sequential \
      | tee -a "$OUTDIR/ppo_throughput.jsonl" ;;
  iql-cost)         # issue 6: IQL gradient steps/s for K=1 and K=8, phase 2 beside one PPO candidate
    timeout 540 python3 benchmarks/iql_throughput.py --no-render | tee "$OUTDIR/iql_throughput.jsonl" ;;
  ranking|ranking-offline|ranking-online|ranking-beta|ranking-mix|ranking-warm) # issue 6/24: offline (IQL) vs online (PPO) ranking
    # ranking-offline: phase-1 PPO dataset, then the 8 new candidates by IQL + rollout; ranking-online:
    # the same candidates by full PPO. They need nothing of each other, so they can run on different
    # machines; the report stage reads only their JSON and runs on a CPU:
    #   python experiments/offline_vs_online_ranking.py --out runs/ranking --stage report (same flags)
    # Investigating a low rho (session 5: every IQL policy trotted alike): ranking-beta makes the
    # trot dataset again (runs/ranking_beta) and ranks it with IQL beta 3 (a replicate of the first
    # offline stage) and 10 (tag b10); ranking-mix does both on a dataset of the trot plus the pace's
    # and bound's offsets (runs/ranking_mix). Report each against the one online stage, e.g.
    #   --out runs/ranking_mix --online-from runs/ranking --stage report [--tag b10]
    # ranking-warm (issue 24) makes the mixed dataset again (it now saves the phase-1 policies) and
    # ranks it with IQL from scratch, with every actor started as the phase-1 trot policy (tag warm)
    # and with expectile 0.9 (tag e9); report each against an online stage run with the same code
    # (ranking-online: the judge's episodes now draw their starts, so session 6's online.json is
    # from another protocol).
    # Stages resume from checkpoints on a machine that is still warm. One deadline for the whole call.
    out=runs/ranking; extra=()
    case "$step" in
      ranking) stages="phase1 offline online report";;
      ranking-offline) stages="phase1 offline";;
      ranking-online) stages="online";;
      ranking-beta) out=runs/ranking_beta; stages="phase1 offline offline:b10";;
      ranking-warm) out=runs/ranking_mix; extra=(--phase1-mix); stages="phase1 offline offline:warm offline:e9";;
      *) out=runs/ranking_mix; extra=(--phase1-mix); stages="phase1 offline offline:b10";;
    esac
    rank_args=(--out "$out" --num-envs 1024 --phase1-envs 2048 --phase1-iterations 500 \
      --online-iterations 600 --collect-every 5 --iql-steps 100000 --no-render "${extra[@]}")
    t0=$SECONDS
    for item in $stages; do
      left=$((570 - (SECONDS - t0))); [ "$left" -gt 10 ] || break
      case "$item" in
        offline:b10) variant=(--tag b10 --iql-beta 10);;
        offline:warm) variant=(--tag warm --iql-actor-init phase1);;
        offline:e9) variant=(--tag e9 --iql-expectile 0.9);;
        *) variant=();;
      esac
      timeout "$left" python3 experiments/offline_vs_online_ranking.py --stage "${item%%:*}" "${rank_args[@]}" \
        "${variant[@]}" 2>&1 | tee -a "$OUTDIR/ranking.log" | grep -v '^\[ppo\] it'
    done
    mkdir -p "$OUTDIR/$(basename "$out")"; cp "$out"/*.json "$OUTDIR/$(basename "$out")/" 2>/dev/null
    # Untar ranking_offline.tgz here and carry runs/ranking to run `finetune` on a fresh machine.
    if [ -d "$out/offline/warm_start" ]; then
      tar czf "$OUTDIR/$(basename "$out")_offline.tgz" "$out/offline.json" "$out/offline/warm_start"
    fi ;;
  finetune)         # issue 6: PPO from the ranking's IQL warm start vs from scratch (needs ranking-offline)
    timeout 570 python3 experiments/finetune_from_iql.py --out runs/finetune --from-ranking runs/ranking \
      --num-envs 4096 --iterations 300 | tee "$OUTDIR/finetune.jsonl" ;;
  demos)
    use_egl; python3 -m maroesl_jax demo-clips --out demos ;;
  learn-*)          # issue 8: the whole pipeline on one demo clip (resumable: repeat the call)
    # Own compilation cache per step: learn and sds share programs, and whichever ran second
    # would load them from the first one's cache (session 3: sds after learn on one machine).
    # SHARED_CACHE=1 shares one cache between learn-* steps: "a second skill on the same machine".
    if [ "${SHARED_CACHE:-0}" = 1 ]; then export MAROESL_XLA_CACHE=/tmp/xla_cache_learn_shared
    else export MAROESL_XLA_CACHE="/tmp/xla_cache_$step"; fi
    use_egl; g="${step#learn-}"; [ -f "demos/$g.mp4" ] || python3 -m maroesl_jax demo-clips --out demos --gaits "$g"
    # --gait: from a side view of our renders trot and pace look alike; learn trains no guess.
    timeout "${LEARN_TIMEOUT:-570}" python3 -m maroesl_jax learn "demos/$g.mp4" --gait "$g" --out "runs/learn_$g" \
      2> >(tee -a "$OUTDIR/learn_$g.err" >&2) | tee -a "$OUTDIR/learn.jsonl"  # progress is on stderr
    cp "runs/learn_$g/report.html" "$OUTDIR/report_$g.html" 2>/dev/null || true
    # The final policy as the NumPy export (issue 26: committed under benchmarks/policies/GAIT/).
    if [ -f "runs/learn_$g/summary.json" ]; then
      python3 -m maroesl_jax export "runs/learn_$g" --out "runs/export_$g" --no-onnx >/dev/null \
        && tar -czf "$OUTDIR/policy_$g.tgz" -C "runs/export_$g" . || echo "export of runs/learn_$g failed"
    fi
    # Table II on a CPU: python experiments/paper_comparison.py --out runs/compare --table-only
    #   --summary summary_learn_GAIT.json --summary summary_sds_GAIT.json ...
    cp "runs/learn_$g/summary.json" "$OUTDIR/summary_learn_$g.json" 2>/dev/null || true
    # Issue 23's profile: compile vs run per stage (from the stage records, finished or not).
    python3 benchmarks/learn_profile.py "runs/learn_$g" --markdown > "$OUTDIR/profile_learn_$g.md" 2>&1 || true
    # One archive: the device tool brings back only so many files per call (session 22: 2 of 14).
    (cd "runs/learn_$g" && tar czf "$OUTDIR/records_learn_$g.tgz" stages precompile.json \
      $(ls -d phase*/round*/bar_checks.json phase*/round*/compile_status.json phase3/bar_checks.json 2>/dev/null)) || true ;;
  phase3-*)         # issue 8: phase 3 again under other hand-off / fine-tune settings, on learn-GAIT's finished run
    # runs/ survives only while the machine stays warm: call right after `learn-GAIT`. The variants
    # share learn's compilation cache (same programs where the settings allow), so their fine-tune
    # minutes are not comparable with the base run's cold ones; their judge scores are.
    export MAROESL_XLA_CACHE="/tmp/xla_cache_learn-${step#phase3-}"
    use_egl; g="${step#phase3-}"
    [ -f "runs/learn_$g/summary.json" ] || { echo "runs/learn_$g is not finished on this machine: run learn-$g first"; exit 2; }
    # Base: the default start (the IQL pick or the phase-1 best, whichever judges higher;
    # design.phase3_start "better"); fromiql: always from IQL (std capped at the phase-1 best's),
    # as before session 14; noanchor: the default start without the KL anchor. Then the judge's
    # seed noise on the base run's final pick (issue 24: "by more than the judge's seed noise").
    timeout 480 python3 experiments/phase3_variants.py "runs/learn_$g" \
      --variant fromiql design.phase3_start=iql \
      --variant noanchor finetune.anchor=none finetune.anchor_coef=0 \
      | tee "$OUTDIR/phase3_variants_$g.jsonl"
    timeout 90 python3 experiments/judge_noise.py "runs/learn_$g" --seeds 3 | tee "$OUTDIR/judge_noise_$g.jsonl"
    for v in runs/learn_"$g"__*/; do
      [ -f "$v/summary.json" ] && cp "$v/summary.json" "$OUTDIR/summary_$(basename "$v").json"
      [ -f "$v/report.html" ] && cp "$v/report.html" "$OUTDIR/report_$(basename "$v").html"
    done ;;
  sds-*)
    export MAROESL_XLA_CACHE="/tmp/xla_cache_$step"
    use_egl; g="${step#sds-}"; [ -f "demos/$g.mp4" ] || python3 -m maroesl_jax demo-clips --out demos --gaits "$g"
    timeout 570 python3 -m maroesl_jax baseline-sds "demos/$g.mp4" --gait "$g" --out "runs/sds_$g" \
      2> >(tee -a "$OUTDIR/sds_$g.err" >&2) | tee -a "$OUTDIR/sds.jsonl"
    cp "runs/sds_$g/summary.json" "$OUTDIR/summary_sds_$g.json" 2>/dev/null || true
    python3 benchmarks/learn_profile.py "runs/sds_$g" --markdown > "$OUTDIR/profile_sds_$g.md" 2>&1 || true ;;
  compile-flags)    # issue 23: XLA's GPU flags, compile s vs run steps/s of phase 1's chunk (cold, no cache)
    timeout 575 python3 benchmarks/compile_flags.py ${FLAG_SETTINGS:---setting autotune0 --setting none --setting triton_any} \
      --timeout 185 | tee "$OUTDIR/compile_flags.jsonl" ;;
  determinism)      # known gap: are GPU runs bit-reproducible, and what do XLA's deterministic ops cost?
    timeout 400 python3 benchmarks/gpu_determinism.py --child-timeout 120 | tee "$OUTDIR/gpu_determinism.jsonl" ;;
  dataset-read)     # issue 8: reading a default-size phase-1 dataset back (learn did so between stages until session 9)
    timeout 200 python3 benchmarks/dataset_read_cost.py | tee "$OUTDIR/dataset_read_cost.jsonl" ;;
  final-eval-cost)  # the final evaluation's programs, cold: carry runs/s5_policy_trot (a save_policy dir)
    timeout 300 python3 benchmarks/final_eval_cost.py "${POLICY:-runs/s5_policy_trot}" | tee "$OUTDIR/final_eval_cost.jsonl" ;;
  sim2sim-*)        # issue 9: needs the policy of the `gaits` step
    g="${step#sim2sim-}"
    timeout 570 python3 experiments/sim_to_sim.py "runs/gaits/policy_$g" | tee -a "$OUTDIR/sim2sim.jsonl" ;;
  *) echo "unknown step $step"; exit 2 ;;
esac
