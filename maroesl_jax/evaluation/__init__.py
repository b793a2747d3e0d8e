"""Judging and evaluating policies: judge rollouts, keypoint tracks and DTW, sim-to-sim, export.

- `rollouts`: what a rollout measures (falls, episodes, speed vs command, gait match), the
  judge's view of it (`rollout_summary`), and the one `task_for` (GaitSpec -> env task) and
  `control_dt` every evaluation uses.
- `judge_rollouts`: `evaluate_policies`, the judge's rollouts of K policies for every phase
  (`EvalConfig`, `CandidateEval`, `OfflineEvaluation`, frame grids).
- `final_eval`: `evaluate` and its `EvalReport`, one policy's final evaluation in MJX (falls,
  speed vs command, trunk height, gait), also `maroesl eval`'s.
- `keypoints`: exact 2D projections of base/hips/knees/feet through a MuJoCo camera, side-view
  rendering of rollouts, and an OpenCV Lucas-Kanade point tracker for videos.
- `dtw`: exact DTW under a Sakoe-Chiba band (NumPy and JAX), frame normalization, resampling.
- `sim2sim`: the CPU-MuJoCo deployment loop (full collisions, strict solver, randomization,
  pushes) and the same protocol in MJX, summarized identically.
- `export` / `policy_numpy`: `maroesl export RUN_DIR` (NumPy module + npz + deploy.json + ONNX).
- `plots`: thigh-joint traces, DTW bar chart, contact patterns (OpenCV, no matplotlib).
- `likeness`: a rollout's rendering vs the user's clip, through the video analysis (any clip).
- `demo_clips`: synthetic side-view clips of the Go2 with ground truth (`maroesl demo-clips`).

Submodules import lazily (MuJoCo, JAX and OpenCV load only when used).
"""
