"""Gait description shared by the video analysis, reward templates, metrics and judge.

Convention: feet are ordered FL, FR, RL, RR. A gait is given by each foot's phase
offset in cycles ([0, 1)) on one global gait clock. A foot is in stance while its
own clock (global phase + offset, mod 1) is below the duty factor. This is the
Walk-These-Ways convention written out per foot: trot pairs FL with RR, pace pairs
the two left feet, bound pairs the two front feet, pronk moves all four together.
"""

from __future__ import annotations

import dataclasses
import math

FEET = ("FL", "FR", "RL", "RR")

# Per-foot offsets (cycles) for FL, FR, RL, RR. "walk" is a lateral-sequence walk.
GAIT_OFFSETS: dict[str, tuple[float, float, float, float]] = {
    "trot": (0.0, 0.5, 0.5, 0.0),
    "pace": (0.0, 0.5, 0.0, 0.5),
    "bound": (0.0, 0.0, 0.5, 0.5),
    "pronk": (0.0, 0.0, 0.0, 0.0),
    "walk": (0.0, 0.5, 0.25, 0.75),  # touchdowns FL, RR, FR, RL: lateral sequence
}
GAIT_NAMES = tuple(GAIT_OFFSETS)
# "hop" is what users often call a pronk.
GAIT_ALIASES = {
    "hop": "pronk",
    "stot": "pronk",
    "stott": "pronk",
    "pacing": "pace",
    "trotting": "trot",
    "bounding": "bound",
    "pronking": "pronk",
    "walking": "walk",
}


def majority_gait(classes: list[str]) -> str:
    """The most frequent gait class of several episodes (ties: the first seen, so never set order)."""
    counts: dict[str, int] = {}
    for c in classes:
        counts[c] = counts.get(c, 0) + 1
    return max(counts, key=counts.get)


def canonical_gait(name: str) -> str:
    """Map a user's gait word to one of GAIT_NAMES, or raise ValueError listing them."""
    key = name.strip().lower()
    key = GAIT_ALIASES.get(key, key)
    if key not in GAIT_OFFSETS:
        raise ValueError(
            f"unknown gait {name!r}; known gaits: {', '.join(GAIT_NAMES)} "
            f"(aliases: {', '.join(GAIT_ALIASES)})"
        )
    return key


@dataclasses.dataclass(frozen=True)
class GaitSpec:
    """What a skill should look like, in numbers a reward and a metric can use.

    name: gait class ("trot", "pace", "bound", "pronk", "walk", or "free" for custom offsets).
    stride_hz: strides per second (one full cycle of every foot).
    duty: fraction of the stride each foot is in stance, in (0, 1).
    offsets: per-foot phase offsets in cycles, feet FL, FR, RL, RR.
    forward_speed: commanded forward speed of the base, m/s (body x).
    base_height: target base height above the ground, m.
    foot_clearance: target swing-foot height above the ground, m.
    """

    name: str = "trot"
    stride_hz: float = 2.5
    duty: float = 0.5
    offsets: tuple[float, float, float, float] = GAIT_OFFSETS["trot"]
    forward_speed: float = 0.6
    base_height: float = 0.27
    foot_clearance: float = 0.08

    def __post_init__(self):
        if not 0.0 < self.duty < 1.0:
            raise ValueError(f"GaitSpec.duty must be in (0, 1), got {self.duty}")
        if not 0.1 <= self.stride_hz <= 10.0:
            raise ValueError(f"GaitSpec.stride_hz must be in [0.1, 10] Hz, got {self.stride_hz}")
        if len(self.offsets) != 4 or not all(math.isfinite(o) for o in self.offsets):
            raise ValueError(f"GaitSpec.offsets needs 4 finite numbers (FL, FR, RL, RR), got {self.offsets}")
        object.__setattr__(self, "offsets", tuple(float(o) % 1.0 for o in self.offsets))

    @classmethod
    def for_gait(cls, name: str, **overrides) -> "GaitSpec":
        """The default spec of a named gait; keyword overrides replace any field."""
        gait = canonical_gait(name)
        defaults = dict(GAIT_DEFAULTS[gait])
        defaults.update(overrides)
        return cls(name=gait, offsets=GAIT_OFFSETS[gait], **defaults)

    @classmethod
    def for_gait_like(cls, name: str, trained: "GaitSpec | None") -> "GaitSpec":
        """Gait `name`'s pattern at a trained policy's clock and command (its defaults without
        one): what to compare a policy with under another gait's label."""
        keep = (
            {} if trained is None else dict(stride_hz=trained.stride_hz, forward_speed=trained.forward_speed)
        )
        return cls.for_gait(name, **keep)

    def relative_offsets(self) -> tuple[float, float, float]:
        """Phase of FR, RL, RR relative to FL, in cycles [0, 1)."""
        fl = self.offsets[0]
        return tuple((o - fl) % 1.0 for o in self.offsets[1:])  # type: ignore[return-value]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GaitSpec":
        d = dict(d)
        d["offsets"] = tuple(d["offsets"])
        return cls(**d)


# Defaults per gait for a Go2 (WTW ranges: 2-4 Hz, duty 0.5; clearance 6-10 cm for trots).
GAIT_DEFAULTS: dict[str, dict] = {
    "trot": dict(stride_hz=2.5, duty=0.5, forward_speed=0.6, base_height=0.27, foot_clearance=0.08),
    "pace": dict(stride_hz=2.5, duty=0.5, forward_speed=0.5, base_height=0.27, foot_clearance=0.08),
    "bound": dict(stride_hz=2.5, duty=0.45, forward_speed=0.6, base_height=0.27, foot_clearance=0.08),
    "pronk": dict(stride_hz=2.0, duty=0.45, forward_speed=0.3, base_height=0.27, foot_clearance=0.08),
    "walk": dict(stride_hz=1.5, duty=0.7, forward_speed=0.3, base_height=0.27, foot_clearance=0.06),
}


def circular_distance(a: float, b: float) -> float:
    """Distance between two phases in cycles, in [0, 0.5]."""
    d = (a - b) % 1.0
    return min(d, 1.0 - d)
