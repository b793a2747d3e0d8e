"""Dynamic time warping of motion sequences (keypoint tracks, joint angles, foot heights).

    d = dtw_distance(a, b, band=0.1)                     # a [n, D], b [m, D]
    d = keypoint_dtw(demo_px, demo_fps, rollout_px, rollout_fps)   # [T, K, 2] pixel tracks

Exact DTW under a Sakoe-Chiba band, with the symmetric step pattern (a diagonal step costs
2 d(i, j), a horizontal or vertical one d(i, j)), so every alignment of an n- and an m-frame
sequence weighs n + m frame costs. The reported `distance` is total / (n + m): the mean
frame-to-frame distance along the best alignment, comparable across sequence lengths.

The band is symmetric in normalized time: cell (i, j) is allowed when
|i / (n-1) - j / (m-1)| <= band, so dtw(a, b) == dtw(b, a) for unequal lengths too.

Row recurrence (why it vectorizes): with c_j = min(D[i-1, j-1] + 2 d_ij, D[i-1, j] + d_ij)
the horizontal steps give D[i, j] = min_{k <= j} (c_k + d_{i,k+1} + ... + d_{i,j})
= S_j + cummin_k (c_k - S_k), with S the prefix sum of row i. One cumulative minimum per row:
NumPy does a row in one vector op, JAX scans rows (jit/vmap-able, `dtw_jax`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class DTWResult:
    """distance: total / (n + m), the per-frame-normalized DTW distance.
    total: summed weighted frame costs of the best alignment. path: [L, 2] index pairs (i, j)
    from (0, 0) to (n-1, m-1) (None when not asked for). band: the band actually used."""

    distance: float
    total: float
    n: int
    m: int
    band: float
    path: np.ndarray | None = None

    def to_dict(self) -> dict:
        return dict(distance=self.distance, total=self.total, n=self.n, m=self.m, band=self.band)


# ----------------------------------------------------------------------------- preprocessing


def as_sequence(x, name: str = "sequence") -> np.ndarray:
    """[T, ...] -> [T, D] float64; a 1-D input is one feature per frame."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim < 2 or a.shape[0] < 1:
        raise ValueError(f"{name} must be [T, ...] with T >= 1 frames, got shape {a.shape}")
    return a.reshape(a.shape[0], -1)


def resample(seq, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling along time [T, ...] from fps_in to fps_out (same duration).

    NaN entries stay NaN where either neighbour is NaN (lost tracks are not invented).
    """
    if not (fps_in > 0 and fps_out > 0):
        raise ValueError(f"frame rates must be positive, got fps_in={fps_in}, fps_out={fps_out}")
    x = np.asarray(seq, dtype=np.float64)
    n = x.shape[0]
    if n < 2 or math.isclose(fps_in, fps_out):
        return x.copy()
    duration = (n - 1) / fps_in
    m = int(math.floor(duration * fps_out + 1e-9)) + 1
    t = np.arange(m) * (fps_in / fps_out)  # positions in input frames
    lo = np.clip(np.floor(t).astype(int), 0, n - 1)
    hi = np.clip(lo + 1, 0, n - 1)
    w = (t - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return (1.0 - w) * x[lo] + w * x[hi]


def normalize_frames(points, center: str = "mean") -> np.ndarray:
    """Centre and scale each frame of a 2-D point set [T, K, 2] (NaN = missing point).

    Centre: the mean of the frame's points ("mean") or the first point ("first", e.g. the
    base keypoint). Scale: the RMS distance of the points from that centre, so the camera
    distance, image size and position in the image drop out and only the pose remains.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2:
        raise ValueError(f"points must be [T, K, 2] pixel coordinates, got shape {p.shape}")
    if center == "mean":
        c = np.nanmean(p, axis=1, keepdims=True)
    elif center == "first":
        c = p[:, :1]
    else:
        raise ValueError(f"center must be 'mean' or 'first', got {center!r}")
    d = p - c
    with np.errstate(invalid="ignore"):
        scale = np.sqrt(np.nanmean(np.sum(d * d, axis=-1), axis=1))
    scale = np.where(np.isfinite(scale) & (scale > 1e-9), scale, np.nan)
    return d / scale[:, None, None]


def standardize(seq, eps: float = 1e-8) -> np.ndarray:
    """Zero mean, unit variance per feature over time (for joint-angle or height cycles whose
    features have different ranges)."""
    x = as_sequence(seq)
    return (x - x.mean(axis=0)) / (x.std(axis=0) + eps)


def _frame_costs(a: np.ndarray, b: np.ndarray, chunk_elems: int = 4_000_000) -> np.ndarray:
    """[n, m] Euclidean distances between frames, from direct differences (identical frames
    cost exactly 0). NaN features are left out of a pair's sum (rescaled to the feature
    count); a pair with no feature in common costs the largest finite cost."""
    n, m, dims = len(a), len(b), a.shape[1]
    cost = np.empty((n, m))
    rows = max(1, chunk_elems // max(1, m * dims))
    has_nan = bool(np.isnan(a).any() or np.isnan(b).any())
    for s in range(0, n, rows):
        diff = a[s : s + rows, None, :] - b[None, :, :]
        if not has_nan:
            cost[s : s + rows] = np.sqrt(np.sum(diff * diff, axis=-1))
            continue
        valid = ~np.isnan(diff)
        count = valid.sum(-1)
        sq = np.where(valid, diff * diff, 0.0).sum(-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cost[s : s + rows] = np.where(count > 0, np.sqrt(sq * dims / np.maximum(count, 1)), np.nan)
    if has_nan:
        finite = np.isfinite(cost)
        cost = np.where(finite, cost, cost[finite].max() if finite.any() else 1.0)
    return cost


def _band_limits(n: int, m: int, band: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-row allowed column range [lo_i, hi_i] of the normalized-time Sakoe-Chiba band.

    The band is widened to the smallest value that keeps a connected path (one frame of the
    shorter sequence), so a too-narrow band never makes the distance infinite.
    """
    if n == 1 or m == 1:
        return np.zeros(n, int), np.full(n, m - 1), 1.0
    band = float(max(band, 1.0 / (min(n, m) - 1) + 1e-9))
    u = np.arange(n) / (n - 1)
    lo = np.ceil((u - band) * (m - 1) - 1e-9).astype(int)
    hi = np.floor((u + band) * (m - 1) + 1e-9).astype(int)
    return np.clip(lo, 0, m - 1), np.clip(hi, 0, m - 1), band


def _check_band(band) -> float:
    if band is None:
        return 1.0
    band = float(band)
    if not band > 0:
        raise ValueError(
            f"band is the Sakoe-Chiba half-width as a fraction of the sequence (0, 1]; got {band}"
        )
    return min(band, 1.0)


# ----------------------------------------------------------------------------- NumPy DTW


def dtw(a, b, band: float | None = 0.1, return_path: bool = False) -> DTWResult:
    """Exact DTW of a [n, D] and b [m, D] (any per-frame features) under a Sakoe-Chiba band.

    band: half-width as a fraction of the (normalized) time axis, e.g. 0.1; None = no band.
    """
    a, b = as_sequence(a, "a"), as_sequence(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b need the same features per frame, got {a.shape[1]} and {b.shape[1]}")
    n, m = len(a), len(b)
    cost = _frame_costs(a, b)
    lo, hi, used = _band_limits(n, m, _check_band(band))
    cols = np.arange(m)
    D = np.full((n, m), np.inf)
    inband = (cols >= lo[0]) & (cols <= hi[0])
    # First row: the start cell weighs 2 (so every path weighs n + m), then horizontal steps.
    row = np.where(inband, np.cumsum(cost[0]) + cost[0, 0], np.inf)
    D[0] = row
    for i in range(1, n):
        d = cost[i]
        prev = D[i - 1]
        diag = np.concatenate([[np.inf], prev[:-1]]) + 2.0 * d
        c = np.minimum(diag, prev + d)
        inband = (cols >= lo[i]) & (cols <= hi[i])
        c = np.where(inband, c, np.inf)
        s = np.cumsum(d)
        row = s + np.minimum.accumulate(c - s)
        D[i] = np.where(inband, row, np.inf)
    total = float(D[-1, -1])
    path = _backtrack(D, cost) if return_path else None
    return DTWResult(distance=total / (n + m), total=total, n=n, m=m, band=used, path=path)


def _backtrack(D: np.ndarray, cost: np.ndarray) -> np.ndarray:
    i, j = D.shape[0] - 1, D.shape[1] - 1
    path = [(i, j)]
    while i > 0 or j > 0:
        options = []
        if i > 0 and j > 0:
            options.append((D[i - 1, j - 1] + 2.0 * cost[i, j], i - 1, j - 1))
        if i > 0:
            options.append((D[i - 1, j] + cost[i, j], i - 1, j))
        if j > 0:
            options.append((D[i, j - 1] + cost[i, j], i, j - 1))
        _, i, j = min(options)
        path.append((i, j))
    return np.asarray(path[::-1])


def dtw_reference(a, b, band: float | None = 0.1) -> float:
    """Plain double-loop DTW (per-frame-normalized), for testing the vectorized versions."""
    a, b = as_sequence(a, "a"), as_sequence(b, "b")
    n, m = len(a), len(b)
    cost = _frame_costs(a, b)
    lo, hi, _ = _band_limits(n, m, _check_band(band))
    D = np.full((n + 1, m + 1), np.inf)  # padded: D[i + 1, j + 1] is cell (i, j)
    for i in range(n):
        for j in range(lo[i], hi[i] + 1):
            d = cost[i, j]
            if i == 0 and j == 0:
                D[1, 1] = 2.0 * d  # the start cell weighs 2, so every path weighs n + m
                continue
            D[i + 1, j + 1] = min(D[i, j] + 2.0 * d, D[i, j + 1] + d, D[i + 1, j] + d)
    return float(D[n, m] / (n + m))


# ----------------------------------------------------------------------------- JAX DTW


def dtw_jax(a, b, band: float | None = 0.1):
    """Per-frame-normalized DTW distance in JAX (same recurrence and band as `dtw`).

    Shapes are static under jit; vmap over a batch of equal-length pairs works. The band
    limits are computed from the static lengths on the host. NaN features are not handled
    here (use `dtw` for tracks with gaps).
    """
    import jax
    import jax.numpy as jnp

    a = jnp.asarray(a, jnp.float32)
    b = jnp.asarray(b, jnp.float32)
    if a.ndim == 1:
        a = a[:, None]
    if b.ndim == 1:
        b = b[:, None]
    n, m = a.shape[0], b.shape[0]
    lo, hi, _ = _band_limits(n, m, _check_band(band))
    cols = np.arange(m)
    inband = jnp.asarray((cols[None, :] >= lo[:, None]) & (cols[None, :] <= hi[:, None]))
    cost = jnp.sqrt(jnp.maximum(jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1), 0.0))
    inf = jnp.float32(jnp.inf)
    first = jnp.where(inband[0], jnp.cumsum(cost[0]) + cost[0, 0], inf)

    def row(prev, inputs):
        d, ok = inputs
        diag = jnp.concatenate([jnp.array([inf]), prev[:-1]]) + 2.0 * d
        c = jnp.where(ok, jnp.minimum(diag, prev + d), inf)
        s = jnp.cumsum(d)
        cur = jnp.where(ok, s + jax.lax.cummin(c - s), inf)
        return cur, None

    last, _ = jax.lax.scan(row, first, (cost[1:], inband[1:]))
    return last[-1] / (n + m)


# ----------------------------------------------------------------------------- front ends


def dtw_distance(
    a,
    b,
    *,
    band: float | None = 0.1,
    fps_a: float | None = None,
    fps_b: float | None = None,
    fps: float | None = None,
    standardize_features: bool = False,
    return_path: bool = False,
) -> DTWResult:
    """DTW of two feature sequences [T, ...] (keypoints already normalized, joint angles
    [T, 12], foot heights [T, 4], ...), resampled to a common frame rate first.

    fps_a / fps_b: frame rates of a and b; fps: the common rate (default: the lower of the
    two, so no sequence is upsampled beyond its information). standardize_features: z-score
    each feature over time, with one shared mean/std from `a` applied to both (so that a
    cycle's amplitude still counts, but features with large ranges do not dominate).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if (fps_a is None) != (fps_b is None):
        raise ValueError("give both fps_a and fps_b (or neither, when the sequences share a frame rate)")
    if fps_a is not None:
        target = fps or min(fps_a, fps_b)
        a, b = resample(a, fps_a, target), resample(b, fps_b, target)
    a, b = as_sequence(a, "a"), as_sequence(b, "b")
    if standardize_features:
        mu, sd = np.nanmean(a, axis=0), np.nanstd(a, axis=0) + 1e-8
        a, b = (a - mu) / sd, (b - mu) / sd
    return dtw(a, b, band=band, return_path=return_path)


def keypoint_features(points, center: str = "mean") -> np.ndarray:
    """[T, K, 2] pixel tracks -> [T, 2K] per-frame centred and scaled coordinates, divided by
    sqrt(K) so that the frame distance is the RMS keypoint distance in body-scale units."""
    p = normalize_frames(points, center=center)
    return p.reshape(p.shape[0], -1) / math.sqrt(p.shape[1])


def motion_features(points) -> np.ndarray:
    """[T, K, 2] pixel tracks -> [T, 2K] motion only: centred on a straight-line fit of the
    centroid over time (the progression across a static view goes, the within-stride bob and
    sway stay; per-frame centring would delete a pronk's bob), one scale per sequence (median
    RMS radius), minus the time-mean pose (a policy's standing posture differs from the clip's
    and would otherwise dominate), divided by the RMS motion (stride amplitude grows with speed)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 2:
        raise ValueError(f"points must be [T, K, 2] pixel coordinates, got shape {p.shape}")
    T, K = p.shape[:2]
    basis = np.stack([np.ones(T), np.arange(T, dtype=np.float64)], axis=1)
    trend = basis @ np.linalg.lstsq(basis, p.mean(axis=1), rcond=None)[0]
    d = p - trend[:, None, :]
    f = d.reshape(T, -1) / (np.median(np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=1))) * math.sqrt(K))
    f = f - f.mean(axis=0)
    return f / max(math.sqrt(float(np.mean(np.sum(f * f, axis=1)))), 1e-9)


FEATURES = ("pose", "motion")


def track_features(points, features: str = "pose", center: str = "mean") -> np.ndarray:
    """keypoint_features ("pose") or motion_features ("motion") of a [T, K, 2] track."""
    if features == "pose":
        return keypoint_features(points, center)
    if features == "motion":
        return motion_features(points)
    raise ValueError(f"features must be one of {FEATURES}, got {features!r}")


def keypoint_dtw(
    points_a,
    fps_a: float,
    points_b,
    fps_b: float,
    *,
    band: float | None = 0.1,
    fps: float | None = None,
    center: str = "mean",
    features: str = "pose",
    return_path: bool = False,
) -> DTWResult:
    """DTW between two keypoint tracks [T, K, 2] with the same K keypoints in the same order
    (e.g. a demo clip's ground truth and a rollout's projection through a similar view).
    features: "pose" (per-frame normalised keypoints) or "motion" (motion_features)."""
    pa, pb = np.asarray(points_a), np.asarray(points_b)
    if pa.shape[1:] != pb.shape[1:]:
        raise ValueError(f"keypoint tracks must have the same keypoints: shapes {pa.shape} and {pb.shape}")
    return dtw_distance(
        track_features(pa, features, center),
        track_features(pb, features, center),
        band=band,
        fps_a=fps_a,
        fps_b=fps_b,
        fps=fps,
        return_path=return_path,
    )


def dtw_matrix(
    demos: dict, rollouts: dict, *, band: float | None = 0.1, center: str = "mean"
) -> tuple[np.ndarray, list, list]:
    """Keypoint DTW of every demo against every rollout: ([len(demos), len(rollouts)], demo
    names, rollout names). demos / rollouts: {skill: track} with `.points` [T, K, 2] and
    `.fps` (keypoints.KeypointTrack). A skill whose own rollout is nearest along its row is
    told apart from the others."""
    rows, cols = list(demos), list(rollouts)
    out = np.zeros((len(rows), len(cols)))
    for i, a in enumerate(rows):
        for j, b in enumerate(cols):
            da, db = demos[a], rollouts[b]
            out[i, j] = keypoint_dtw(da.points, da.fps, db.points, db.fps, band=band, center=center).distance
    return out, rows, cols
