#!/usr/bin/env bash
# GPU runs still owed by the open issues, one step per device call (each < 10 minutes).
#   bash benchmarks/gpu_pending.sh STEP      (on the GPU machine, from the repo root; carry .whl)
# Outputs go to $OUT (the device tool's folder) or ./runs/gpu. runs/ lives on the GPU machine only
# while it stays warm (about 30 s after a call): resume a `learn-*` step, or run `sim2sim-*` after
# `gaits`, with the next call right away, or carry $OUT/gait_policies.tgz back in and untar it first.
set -uo pipefail
source benchmarks/gpu_setup.sh >/dev/null || exit 1
OUTDIR="${OUT:-runs/gpu}"; mkdir -p "$OUTDIR"
step="${1:?step: ppo-throughput | gaits | iql | demos | learn-GAIT | sds-GAIT | sim2sim-GAIT}"
case "$step" in
  ppo-throughput)   # issue 4: PPO vs env-only in one run; K=4 population vs sequential
    timeout 280 python3 benchmarks/ppo_throughput.py --num-envs 8192 | tee "$OUTDIR/ppo_throughput.jsonl"
    timeout 280 python3 benchmarks/ppo_throughput.py --num-envs 4096 --candidates 4 --compare-sequential \
      | tee -a "$OUTDIR/ppo_throughput.jsonl" ;;
  gaits)            # issue 4: trot/bound/pronk from the templates (policies kept for sim-to-sim)
    for g in trot bound pronk; do
      timeout 190 python3 benchmarks/ppo_gait.py --gait "$g" --iterations 700 --max-minutes 2.5 \
        --run-dir "runs/gait_$g" | tee -a "$OUTDIR/ppo_gait.jsonl"
    done
    tar czf "$OUTDIR/gait_policies.tgz" runs/gait_*/policy ;;
  iql)              # issue 6: gradient steps/s for K=1 and 8, phase-2 time beside one PPO candidate
    timeout 560 python3 benchmarks/iql_throughput.py | tee "$OUTDIR/iql_throughput.jsonl" ;;
  demos)
    python3 -m maroesl_jax demo-clips --out demos ;;
  learn-*)          # issue 8: the whole pipeline on one demo clip (resumable: repeat the call)
    g="${step#learn-}"; [ -f "demos/$g.mp4" ] || python3 -m maroesl_jax demo-clips --out demos --gaits "$g"
    timeout 570 python3 -m maroesl_jax learn "demos/$g.mp4" --out "runs/learn_$g" | tee -a "$OUTDIR/learn.jsonl"
    cp "runs/learn_$g/report.html" "$OUTDIR/report_$g.html" 2>/dev/null || true ;;
  sds-*)
    g="${step#sds-}"; [ -f "demos/$g.mp4" ] || python3 -m maroesl_jax demo-clips --out demos --gaits "$g"
    timeout 570 python3 -m maroesl_jax baseline-sds "demos/$g.mp4" --out "runs/sds_$g" | tee -a "$OUTDIR/sds.jsonl" ;;
  sim2sim-*)        # issue 9: needs the policy of the `gaits` step
    g="${step#sim2sim-}"
    timeout 570 python3 experiments/sim_to_sim.py "runs/gait_$g/policy" --gait "$g" | tee -a "$OUTDIR/sim2sim.jsonl" ;;
  *) echo "unknown step $step"; exit 2 ;;
esac
