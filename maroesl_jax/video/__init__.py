"""Video in: reading clips, motion-aware frame selection, gait analysis, synthetic demo clips.

Entry points: `analysis.analyze_video(path, k, gait_hint, start, end, crop) -> VideoAnalysis`,
`selection.select_motion_frames`, `selection.uniform_indices`, `grid.make_grid`,
`grid.comparison_figure`, `demo_clips.write_demo_clips`, `demo_clips.render_demo_clip`.
Submodules are imported on use (rendering needs MuJoCo and a headless GL context).
"""
