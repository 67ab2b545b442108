"""The tracker's settings: motion model, measurement noise, gate and track management.

`TrackerParams` holds every tunable of the ground-vehicle tracker (Sec. 4.2.2,
`companion.tracking.tracker`). The paper gives none of the values; each default says
why it was chosen. The gate's threshold is derived here: the normalised innovation
squared of a consistent filter is chi-square with 2 degrees of freedom, whose CDF is
1 - exp(-x / 2), so the ``gate_prob`` quantile is exactly -2 ln(1 - gate_prob).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

from companion.tracking.motion_models import ConstantAcceleration, MotionModel, Singer
from protocol.fields import check

__all__ = ["MOTION_MODELS", "TrackerParams"]

MOTION_MODELS = ("ca", "singer")


def _finite_positive(name: str, value: float) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    check(ok and math.isfinite(value) and value > 0, name, value,
          "must be a finite number > 0")


@dataclass(frozen=True)
class TrackerParams:
    """Motion model, measurement noise, gate and track-management settings (ours).

    The paper gives none of these values (Sec. 4.2.2 refers to [19] for the model);
    each default below says why it was chosen.
    """

    motion_model: str = "ca"  # "ca" (Eq. 22, white-noise jerk) or "singer"
    # q of the CA model. The acceleration changes by about sqrt(q dt) over a fix
    # interval (Bar-Shalom et al. 2001, Sec. 6.2.3): 0.7 m/s^2 per 0.5 s at the 2 Hz GPS
    # rate, 1.4 m/s^2 per 2 s, the onset of braking or pulling away for cars moving at
    # 2-15 m/s with stop-and-go at junctions.
    jerk_psd_m2_s5: float = 1.0
    # Singer: a car's acceleration decorrelates over a pull-away or braking manoeuvre of
    # a few seconds, and its RMS value in town is about 1 m/s^2.
    singer_tau_s: float = 5.0
    singer_sigma_acc_m_s2: float = 1.0
    default_sigma_m: float = 3.0  # per-axis GPS sigma when a fix states no accuracy
    gate_prob: float = 0.99  # chi-square gate on the 2-DOF NIS
    max_consecutive_rejections: int = 5  # this many in a row re-initialise the track
    # A fix this long after the last one that entered the filter restarts the track: by
    # then the CA prediction's velocity sigma (sqrt(q dt^3 / 3) = 18 m/s at 10 s)
    # exceeds the prior's.
    reinit_gap_s: float = 10.0
    buffer_len: int = 10  # fixes kept for out-of-order replay (5 s at 2 Hz)
    stale_timeout_s: float = 3.0  # no fix for this long: flagged stale
    dead_timeout_s: float = 30.0  # no fix for this long: removed by prune()
    # Prior of a new track: a car at 2-15 m/s in an unknown direction, and at most
    # about 3 m/s^2 of acceleration or braking.
    init_vel_sigma_m_s: float = 10.0
    init_acc_sigma_m_s2: float = 2.0
    # Tracks a companion holds at once (or the scenario's vehicle count, if larger): a
    # flood of forged vehicle ids cannot grow the planning problem, whose cost grows with
    # the square of the node count. Five times the sample scenarios' 12 vehicles.
    max_tracks: int = 64

    def __post_init__(self) -> None:
        check(self.motion_model in MOTION_MODELS, "motion_model", self.motion_model,
              f"must be one of {list(MOTION_MODELS)}")
        for name in (
            "jerk_psd_m2_s5", "singer_tau_s", "singer_sigma_acc_m_s2", "default_sigma_m",
            "reinit_gap_s", "stale_timeout_s", "dead_timeout_s", "init_vel_sigma_m_s",
            "init_acc_sigma_m_s2",
        ):
            _finite_positive(name, getattr(self, name))
        check(
            isinstance(self.gate_prob, float | int) and 0.0 < self.gate_prob < 1.0,
            "gate_prob", self.gate_prob, "must be a probability in (0, 1)",
        )
        for name in ("max_consecutive_rejections", "buffer_len", "max_tracks"):
            value = getattr(self, name)
            check(isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                  name, value, "must be an integer >= 1")
        check(self.dead_timeout_s > self.stale_timeout_s, "dead_timeout_s",
              self.dead_timeout_s, "must be greater than stale_timeout_s")

    @cached_property
    def gate_threshold(self) -> float:
        """The ``gate_prob`` quantile of chi-square with 2 degrees of freedom:
        -2 ln(1 - p), the inverse of its CDF 1 - exp(-x / 2)."""
        return float(-2.0 * math.log1p(-self.gate_prob))

    def motion(self) -> MotionModel:
        """The configured motion model: one (immutable) instance per setting, which the
        trackers share, so that the F(dt), Q(dt) cache finds it by identity."""
        if self.motion_model == "singer":
            return _shared(Singer, self.singer_tau_s, self.singer_sigma_acc_m_s2)
        return _shared(ConstantAcceleration, self.jerk_psd_m2_s5)


@lru_cache(maxsize=16)
def _shared(model: type, *settings: float) -> MotionModel:
    return model(*settings)
