"""Video in: reading clips, motion-aware frame selection, gait analysis.

Entry points: `analysis.analyze_video(path, k, gait_hint, start, end, crop) -> VideoAnalysis`,
`selection.select_motion_frames`, `selection.uniform_indices`, `grid.make_grid`,
`grid.comparison_figure`. Nothing here needs the robot model: synthetic Go2 clips are
`maroesl_jax.evaluation.demo_clips`. Submodules are imported on use.
"""
