"""Stride and gait class from the legs' motion relative to the trunk (video.limbs).

A gait is four legs on one clock: each leg swings once per stride, at its own phase offset.
Seen from the side, the front half of the body shows the two front legs and the rear half the
two rear legs, the near leg of each pair more clearly than the far one (it is closer, larger
and in front). Write the front-half signal F and the rear-half signal R as Fourier series of
the stride frequency f. With a per-leg swing waveform S and the near and far legs weighted a
and b (a >= b):

  F_h = S_h (a e^{2 pi i h phi_FL} + b e^{2 pi i h phi_FR}), R_h likewise with RL and RR.

So at the stride (h = 1):  pronk: F and R in phase, strong;   bound: anti-phase, strong;
                            trot:  anti-phase, weak (a - b);   pace:  in phase, weak (a - b);
and at twice the stride (h = 2) F and R are in phase in all four (anti-phase in a walk).
The dominant frequency f_d of the legs is therefore the stride in a pronk or a bound and twice
the stride in a trot, a pace or a walk. Which one shows in how much of the motion repeats only
every 2 / f_d (near and far legs swapping places), and in the body: a pronk lifts the whole body
once per stride, a bound pitches it. The trot/pace split rests on the weak h = 1 term, so its
confidence falls with the near/far contrast that the clip happens to have.

Everything is fit by least squares on sinusoids of a trial frequency, not read off an FFT: a
clip of two strides has too few samples for spectral peaks to be sharp.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MIN_HZ = 0.7
MAX_HZ = 10.0
GAIT_CLASSES = ("trot", "pace", "bound", "pronk", "walk", "unknown")


def _design(n: int, fps: float, f: float, harmonics) -> np.ndarray:
    """Constant, a quadratic drift (the subject nearing the camera, a slow pan) and sinusoids."""
    t = np.arange(n) / fps
    s = np.linspace(-1.0, 1.0, n)
    cols = [np.ones(n), s, s * s]
    for h in harmonics:
        w = 2 * math.pi * h * f * t
        cols += [np.cos(w), np.sin(w)]
    return np.stack(cols, 1)


def explained(x: np.ndarray, fps: float, f: float, harmonics=(1,)) -> float:
    """Share of the variance of x [T, D] (all columns together) that sinusoids at the
    harmonics of f explain, corrected for the fit's freedom (a noise signal scores ~0)."""
    x = x.reshape(len(x), -1)
    n = len(x)
    a = _design(n, fps, f, harmonics)
    coef, *_ = np.linalg.lstsq(a, x, rcond=None)
    resid = x - a @ coef
    drift = a[:, :3] @ np.linalg.lstsq(a[:, :3], x, rcond=None)[0]
    total = float(((x - drift) ** 2).sum())
    if total <= 0:
        return 0.0
    r2 = 1.0 - float((resid**2).sum()) / total
    return max(0.0, r2 - (a.shape[1] - 3) / max(n - a.shape[1], 1))


def amplitude(x: np.ndarray, fps: float, f: float) -> complex:
    """Complex amplitude of the sinusoid at f in the 1-D signal x (least squares)."""
    a = _design(len(x), fps, f, (1,))
    coef, *_ = np.linalg.lstsq(a, x, rcond=None)
    return complex(coef[3], -coef[4])


def dominant_hz(x: np.ndarray, fps: float, lo: float = MIN_HZ, hi: float = MAX_HZ) -> tuple[float, float]:
    """(frequency, explained share) of the single sinusoid that explains most of x [T, D], at a
    peak of the share inside the search range where there is one.

    The search stops where fewer than ~1.2 cycles fit into the clip."""
    n = len(x)
    lo = max(lo, 1.2 * fps / n)
    hi = min(hi, 0.45 * fps)
    if hi <= lo:
        return float("nan"), 0.0
    grid = np.exp(np.linspace(np.log(lo), np.log(hi), 240))
    share = np.array([explained(x, fps, f) for f in grid])
    # A maximum at either end of the search is no located peak (drift slower than the search's
    # floor, say, a subject speeding up): take the strongest peak inside the range if there is one.
    inner = np.flatnonzero((share[1:-1] >= share[:-2]) & (share[1:-1] >= share[2:]) & (share[1:-1] > 0)) + 1
    i = int(inner[np.argmax(share[inner])]) if len(inner) else int(np.argmax(share))
    # Refine between the neighbours.
    fine = np.linspace(grid[max(0, i - 1)], grid[min(len(grid) - 1, i + 1)], 21)
    s2 = np.array([explained(x, fps, f) for f in fine])
    j = int(np.argmax(s2))
    return float(fine[j]), float(s2[j])


def phase_of(front: np.ndarray, rear: np.ndarray, fps: float, f: float) -> tuple[float, float]:
    """(phase of rear relative to front in cycles [0, 1), weaker / stronger amplitude)."""
    a, b = amplitude(front, fps, f), amplitude(rear, fps, f)
    phase = (math.atan2(b.imag, b.real) - math.atan2(a.imag, a.real)) / (2 * math.pi) % 1.0
    return phase, min(abs(a), abs(b)) / (max(abs(a), abs(b)) + 1e-12)


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, x))))


@dataclasses.dataclass(frozen=True)
class LegEvidence:
    """What the class and the stride rest on (reported as they are).

    dominant_hz / dominant_share: the legs' strongest sinusoid and the share it explains.
    half_gain: share of what that sinusoid leaves unexplained that the half frequency's odd
      harmonics explain: where near and far legs look alike, a trot, a pace or a walk repeats
      its pattern every 1 / f_d but its stride only every 2 / f_d.
    in_phase_fd / in_phase_half: front vs rear legs at f_d and at f_d / 2, from -1 (anti-phase)
      to 1 (in phase), weighted by how clearly both ends show it; from the legs' vertical
      motion.
    vertical_bl / pitch_bl: peak-to-peak body rise and front-minus-rear rise at f_d, in body
      lengths (nan where unknown); body_seen: whether the camera stood still, so that the body's
      own motion is what the clip shows (a tracking camera hides it).
    periodic: share of the legs' motion that the stride's harmonics explain.
    body_at_half: how much more of the body's rise (and pitch) a sinusoid at f_d / 2 explains than
      one at f_d (> 0: the body repeats every 2 / f_d; 0 where unknown).
    pitch_seen: whether the pitch is seen where the rise is not (body_seen False): a camera that
      may follow the subject's position, which its rise then hides, leaves a difference within
      the body (front minus rear) as it is. Only where nothing was compensated (a plain floor).
    feet_share: share of the feet's rise (the lowest points of the subject's front and rear
      halves, where a per-frame mask shows them) that a sinusoid at f_d explains; from
      FEET_SHARE[0] to [1], in_phase_fd goes from the legs' flow's to the feet's (nan where no
      mask).
    """

    dominant_hz: float
    dominant_share: float
    half_gain: float
    in_phase_fd: float
    in_phase_half: float
    vertical_bl: float
    pitch_bl: float
    body_seen: bool
    periodic: float
    body_at_half: float = 0.0
    feet_share: float = float("nan")
    pitch_seen: bool = False

    def to_dict(self) -> dict:
        out = {}
        for k, v in dataclasses.asdict(self).items():
            out[k] = v if isinstance(v, bool) else (None if not np.isfinite(v) else round(float(v), 4))
        return out


# Scales of the evidence (the physics of the gaits, not fitted to clips): a pronk's flight lifts
# the body by ~0.1 body lengths or more, a trot's bob by ~0.02; a bound pitches nose and tail
# ~0.05 body lengths apart, a level gait under 0.02.
FLIGHT_BL = 0.06
PITCH_BL = 0.045
HALF_GAIN = 0.03  # odd-harmonic gain above this: the pattern repeats only every 2 / f_d
PERIODIC_MIN = 0.05  # below this the clip shows no stride
# The feet's rise repeating clearly at f_d tells front from rear better than the legs' flow: a
# mask follows each foot, the flow's cells mix it with the shin above and the floor around. Their
# phase takes over from the flow's as the share the stride explains goes from the first to the
# second (a flight lifts both ends at once and blurs it: a bound's feet repeat less cleanly).
FEET_SHARE = (0.3, 0.6)


def end_signals(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(front, rear) vertical motion of the leg cells [T, rows, cols, 2] (columns rear to front).

    Not the motion energy: at a duty factor near 0.5 (a trot, a pace) a foot moves back in
    stance about as fast as it swings forward, so its speed hardly changes over a stride and
    the energy's phase at the stride is noise. A foot rises and falls in swing only, whatever
    the duty factor."""
    cols = cells.shape[2]
    return cells[:, :, cols // 2 :, 1].mean((1, 2)), cells[:, :, : cols // 2, 1].mean((1, 2))


def in_phase(front: np.ndarray, rear: np.ndarray, fps: float, f: float) -> float:
    """cos(2 pi phase) of rear vs front at f, scaled down where one end barely shows it."""
    phase, contrast = phase_of(front, rear, fps, f)
    return min(1.0, 2.0 * contrast) * math.cos(2 * math.pi * phase)


def leg_evidence(
    cells: np.ndarray,
    fps: float,
    vertical_px: np.ndarray | None,
    pitch_px: np.ndarray | None,
    body_px: float,
    body_seen: bool,
    feet: np.ndarray | None = None,
    pitch_seen: bool = False,
) -> LegEvidence:
    """Measure a clip's legs (see LegEvidence).

    cells: [T, rows, cols, 2] leg flow relative to the trunk (video.limbs), uniformly sampled.
    vertical_px, pitch_px: [T] body rise and pitch velocity against the background (px/frame),
    or None. body_px: body length in the same pixels. feet: [T, 2] front and rear feet heights
    (video.shadow.on_plain_floor), or None.
    """
    pattern = cells.reshape(len(cells), -1)
    fd, share = dominant_hz(pattern, fps)
    nan = float("nan")
    if not np.isfinite(fd):
        return LegEvidence(nan, 0.0, 0.0, 0.0, 0.0, nan, nan, body_seen, 0.0)
    one = explained(pattern, fps, fd, (1, 2))
    half_fit = explained(pattern, fps, fd / 2, (1, 2, 3, 4)) if fd / 2 >= 1.0 * fps / len(pattern) else one
    half_gain = max(0.0, half_fit - one) / max(1e-6, 1.0 - one)
    front, rear = end_signals(cells)
    in_fd = in_phase(front, rear, fps, fd)
    feet_share = float("nan")
    if feet is not None:
        feet_share = explained(feet, fps, fd)
        w = float(np.clip((feet_share - FEET_SHARE[0]) / (FEET_SHARE[1] - FEET_SHARE[0]), 0.0, 1.0))
        in_fd = w * in_phase(feet[:, 0], feet[:, 1], fps, fd) + (1.0 - w) * in_fd
    vert = _excursion(vertical_px, fps, fd) / body_px if vertical_px is not None else nan
    pitch = _excursion(pitch_px, fps, fd) / body_px if pitch_px is not None else nan
    body = [x for x in (vertical_px, pitch_px) if x is not None]
    body_at_half = 0.0
    if body and fd / 2 >= 1.0 * fps / len(pattern):
        signal = np.stack(body, 1)
        body_at_half = explained(signal, fps, fd / 2) - explained(signal, fps, fd)
    return LegEvidence(
        fd,
        share,
        half_gain,
        in_fd,
        in_phase(front, rear, fps, fd / 2),
        vert,
        pitch,
        body_seen,
        max(one, half_fit),
        body_at_half,
        feet_share,
        pitch_seen and not body_seen,
    )


def _excursion(velocity: np.ndarray, fps: float, f: float) -> float:
    """Typical peak-to-peak displacement (px) of a velocity signal over cycles near f: integrate,
    remove the running mean over two cycles, take the 5-95 % range."""
    v = np.asarray(velocity, np.float64)
    z = np.cumsum(v - np.median(v))
    win = max(3, int(round(2 * fps / max(f, 1e-3))))
    kernel = np.ones(win) / win
    z = z - np.convolve(np.pad(z, (win // 2, win - 1 - win // 2), mode="edge"), kernel, mode="valid")
    return float(np.percentile(z, 95) - np.percentile(z, 5))


def classify(ev: LegEvidence) -> tuple[dict, dict]:
    """({class: probability}, {class: stride Hz}) from the evidence (see the module doc)."""
    if not np.isfinite(ev.dominant_hz):
        return {}, {}
    half = _sigmoid((ev.half_gain - HALF_GAIN) / 0.01)
    fly = _sigmoid((ev.vertical_bl - FLIGHT_BL) / 0.015) if np.isfinite(ev.vertical_bl) else 0.0
    pitch = _sigmoid((ev.pitch_bl - PITCH_BL) / 0.012) if np.isfinite(ev.pitch_bl) else 0.0
    body = max(fly, pitch)
    if ev.body_seen:
        # Twice the scale of a flight or a pitch is beyond what any alternating gait's body does
        # (a trot bobs ~0.02 body lengths): the legs' pattern then repeats once per stride, whatever
        # a near/far leg asymmetry makes of the half-stride fit.
        strong = max(
            _sigmoid((ev.vertical_bl - 2 * FLIGHT_BL) / 0.02) if np.isfinite(ev.vertical_bl) else 0.0,
            _sigmoid((ev.pitch_bl - 2 * PITCH_BL) / 0.015) if np.isfinite(ev.pitch_bl) else 0.0,
        )
        # Overridden, the stride is whichever of f_d and f_d / 2 the body's own rise and pitch
        # repeat at (once per stride in these gaits).
        repeats_every_2 = half > 0.5 and strong > 0.5 and ev.body_at_half > 0.0
        half = min(half, 1.0 - strong)
    else:
        repeats_every_2 = False
    # At f_d = stride: both ends' legs together (pronk, bound) or alternating with the near leg
    # showing (pace, trot). A body that flies or pitches says together; a level body leans to
    # alternating, weakly (a small robot's hop lifts it little), and not at all where the camera
    # follows the body and hides its motion. Where only the pitch is sure to show, a level pitch
    # still says "not a bound", a rise that shows still says "together", and a missing rise says
    # nothing (the camera may have followed it): pronk against bound leans neither way.
    if ev.body_seen:
        together = 0.25 + 0.65 * body
    elif ev.pitch_seen:
        together = max(0.25 + 0.65 * pitch, 0.5 + 0.4 * fly)
    else:
        together = 0.5 + 0.4 * body
    in_fd = 0.5 * (1.0 + ev.in_phase_fd)
    in_half = 0.5 * (1.0 + ev.in_phase_half)
    full = 1.0 - half
    # Which of the two: a pronk flies, a bound pitches; front and rear legs in or out of phase.
    lean = 0.5 if ev.pitch_seen or fly + pitch < 0.2 else fly / (fly + pitch)
    pronk_share = 0.5 * in_fd + 0.5 * lean
    scores = {
        "pronk": full * together * pronk_share,
        "bound": full * together * (1 - pronk_share),
        "pace": full * (1 - together) * in_fd + half * in_fd * in_half,
        "trot": full * (1 - together) * (1 - in_fd) + half * in_fd * (1 - in_half),
        "walk": half * (1 - in_fd),
    }
    total = sum(scores.values())
    probs = {k: v / total for k, v in scores.items()} if total > 0 else {k: 0.2 for k in scores}
    fd, f2 = ev.dominant_hz, ev.dominant_hz / 2
    alt = f2 if half > 0.5 else fd
    # A pattern that repeats every 2 / f_d under a body that says "together": one stride per repeat.
    together_hz = f2 if repeats_every_2 else fd
    strides = {"pronk": together_hz, "bound": together_hz, "pace": alt, "trot": alt, "walk": f2}
    return probs, strides


HALF_MIN_STRIDES = 2.0  # each half needs this many strides of its own to be read


def halves_readings(
    cells: np.ndarray,
    fps: float,
    vertical_px: np.ndarray | None,
    pitch_px: np.ndarray | None,
    body_px: float,
    body_seen: bool,
    stride_hz: float,
    feet: np.ndarray | None = None,
    pitch_seen: bool = False,
) -> list[dict]:
    """The class probabilities of the first and the second half of the clip, each read alone;
    [] when a half would hold fewer than HALF_MIN_STRIDES strides. A gait is a steady pattern:
    a post or a passer-by crossing the view, or a camera bump, changes the reading of the
    whole clip but not that of both halves."""
    n = len(cells)
    if not np.isfinite(stride_hz) or n / 2 / fps * stride_hz < HALF_MIN_STRIDES:
        return []
    out = []
    for part in (slice(0, n // 2), slice(n // 2, n)):
        ev = leg_evidence(
            cells[part],
            fps,
            None if vertical_px is None else vertical_px[part],
            None if pitch_px is None else pitch_px[part],
            body_px,
            body_seen,
            None if feet is None else feet[part],
            pitch_seen,
        )
        out.append(classify(ev)[0])
    return out


def steady_confidence(gait: str, confidence: float, halves: list[dict]) -> tuple[float, bool]:
    """(confidence, capped?): a reading that neither half of the clip gives on its own is
    capped at the best half's probability of it."""
    halves = [h for h in halves if h]  # a half without a reading says nothing either way
    if not halves or any(max(h, key=h.get) == gait for h in halves):
        return confidence, False
    best = max((h.get(gait, 0.0) for h in halves), default=0.0)
    return min(confidence, best), best < confidence


def describe(ev: dict) -> list[str]:
    """The evidence in words (LegEvidence.to_dict()), for a person who must pick --gait: what the
    legs and the body did, against the scales classify() reads them on."""
    if not ev or ev.get("dominant_hz") is None:
        return ["no periodic leg motion found"]

    def phase(x: float, together: str, apart: str) -> str:
        if x > 0.3:
            return f"in phase ({x:+.2f}: {together})"
        if x < -0.3:
            return f"out of phase ({x:+.2f}: {apart})"
        return f"neither in nor out of phase ({x:+.2f})"

    def size(x, scale: float, word: str, yes: str, whose: str) -> str:
        if x is None:
            return f"{word} unknown"
        return f"{word} {x:.3f} body lengths ({yes if x > scale else 'level'}; {whose} is over {scale:g})"

    half = ev.get("half_gain") or 0.0
    fd, at_half = ev.get("in_phase_fd") or 0.0, ev.get("in_phase_half") or 0.0
    if half > HALF_GAIN:  # the legs' repeat is half a stride (classify's alternating branch)
        legs = [
            f"legs repeat at {ev['dominant_hz']:.2f} Hz; every second repeat differs (gain {half:.2f}): near "
            "and far legs take turns, so the stride is half that",
            f"front vs rear legs at each repeat: {phase(fd, 'trot or pace', 'walk')}",
            f"front vs rear legs over a stride: {phase(at_half, 'pace', 'trot')}",
        ]
    else:
        legs = [
            f"legs repeat at {ev['dominant_hz']:.2f} Hz, the stride; near and far legs not told apart "
            f"(gain {half:.2f})",
            f"front vs rear legs: {phase(fd, 'pronk or pace', 'bound or trot')}",
        ]
    lines = legs + [
        f"body: {size(ev.get('vertical_bl'), FLIGHT_BL, 'rise', 'flies', 'a pronk')}; "
        f"{size(ev.get('pitch_bl'), PITCH_BL, 'pitch', 'pitches', 'a bound')}",
    ]
    feet = ev.get("feet_share")
    if feet is not None and feet >= FEET_SHARE[0]:
        lines.append(
            f"front vs rear read {'' if feet >= FEET_SHARE[1] else 'partly '}from the feet's rise on a plain "
            f"floor (the stride explains {feet:.2f} of it)"
        )
    if ev.get("pitch_seen"):
        lines.append("the camera may follow the body on a plain floor: its rise is hidden, its pitch is read")
    elif not ev.get("body_seen", True):
        lines.append("the camera moves or follows the body, so its own rise and pitch are uncertain")
    return lines
