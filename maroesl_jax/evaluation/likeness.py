"""How alike a rollout and the user's clip move, in the video analysis's own feature space.

Keypoint DTW needs ground-truth keypoints, which only our rendered clips carry. Any clip, and a
rendering of the policy's rollout, can be put through the same analysis instead: the legs'
motion relative to the trunk in the window that follows the subject (video.limbs). Each
sequence is centred and scaled by its own RMS (the two videos differ in pixel scale and frame
rate), resampled to a common rate and compared by DTW under a Sakoe-Chiba band.
"""

from __future__ import annotations

import os

import numpy as np

from maroesl_jax.evaluation import dtw as dtwlib
from maroesl_jax.video import analysis


def leg_features(path: str | os.PathLike, **read) -> tuple[np.ndarray, float]:
    """([T, D] scaled leg cells, fps) of a clip; ValueError when its legs cannot be read."""
    # The flow's boxes as they are (AnalysisConfig.plain_floor): one feature space for both sides.
    config = analysis.AnalysisConfig(plain_floor=False)
    _, diag = analysis.analyze_clip(analysis.read_clip(path, **read), config=config)
    if diag.leg_cells is None:
        raise ValueError(f"{path}: no subject whose legs could be read")
    cells = diag.leg_cells.reshape(len(diag.leg_cells), -1).astype(np.float64)
    cells = cells - cells.mean(axis=0)
    return cells / (float(np.sqrt((cells**2).mean())) + 1e-9), float(diag.fps)


def feature_dtw(a: tuple[np.ndarray, float], b: tuple[np.ndarray, float], band: float = 0.1) -> float:
    """DTW distance (mean per-step cost) of two leg_features results."""
    return float(dtwlib.dtw_distance(a[0], b[0], fps_a=a[1], fps_b=b[1], band=band).distance)


def video_dtw(clip: str | os.PathLike, rollout: str | os.PathLike, band: float = 0.1) -> float:
    """feature_dtw of a clip and a rendered rollout, both from their files."""
    return feature_dtw(leg_features(clip), leg_features(rollout), band=band)
