"""Frozen parameter sets shared by every process, with the paper's defaults.

Each field cites its source: Table 1 (radio), Table 2 (fleet and planner),
PAPER-NOTES (where the paper is silent), or "ours" for a documented choice of
this project. Each class validates itself when built and raises `ProtocolError`
naming the field, so a bad scenario or a bad call fails at construction, not
deep inside a planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.fields import check

__all__ = [
    "RadioParams",
    "FleetParams",
    "PlannerParams",
    "TrafficParams",
    "SitlParams",
    "RANGE_POLICIES",
    "METRICS",
    "HORIZON_PRESETS_S",
]

RANGE_POLICIES = ("none", "cut")
METRICS = ("gmc", "wcc", "mgmc")

# Table 3, time intervals between the five horizon steps. The 20 s row prints only
# four intervals; PAPER-NOTES reads it as (0.5, 4.5, 5, 5, 5). The 10 s row sums to 9 s
# as printed and is kept so.
HORIZON_PRESETS_S: dict[int, tuple[float, ...]] = {
    5: (0.5, 0.5, 1.0, 1.0, 2.0),
    10: (0.5, 0.5, 2.0, 3.0, 3.0),
    15: (0.5, 2.5, 3.0, 4.0, 5.0),
    20: (0.5, 4.5, 5.0, 5.0, 5.0),
    25: (0.5, 4.5, 6.0, 6.0, 8.0),
}


def _positive(name: str, value: float) -> None:
    check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")


def _non_negative(name: str, value: float) -> None:
    check(math.isfinite(value) and value >= 0, name, value, "must be a finite number >= 0")


@dataclass(frozen=True)
class RadioParams:
    """Link model, Eqs. 1-8."""

    tx_power_w: float = 0.01  # P_i, Table 1
    noise_power_w: float = 1e-9  # sigma^2, Table 1
    path_loss_exponent: float = 3.0  # alpha, Table 1
    antenna_gain: float = 1.0  # C, Table 1
    snr_threshold: float = 1.0  # gamma (0 dB), PAPER-NOTES
    building_penalty_per_m: float = 1.0  # W_pb of Eq. 6, PAPER-NOTES
    min_uav_altitude_m: float = 30.0  # Eq. 7 threshold, ours (not in the paper)
    height_penalty: float = 100.0  # W_ph of Eq. 7, ours (not in the paper)
    range_policy: str = "none"  # PAPER-NOTES: "none" or "cut"
    max_range_m: float = 300.0  # Table 1
    # With range_policy="cut", a link longer than max_range_m weighs
    # range_cut_weight + W_t: large and finite, so the tree still spans every node
    # and the order among cut links is kept (ours).
    range_cut_weight: float = 1.0e4

    def __post_init__(self) -> None:
        _positive("tx_power_w", self.tx_power_w)
        _positive("noise_power_w", self.noise_power_w)
        _positive("path_loss_exponent", self.path_loss_exponent)
        _positive("antenna_gain", self.antenna_gain)
        _positive("snr_threshold", self.snr_threshold)
        _non_negative("building_penalty_per_m", self.building_penalty_per_m)
        _non_negative("min_uav_altitude_m", self.min_uav_altitude_m)
        _non_negative("height_penalty", self.height_penalty)
        check(
            self.range_policy in RANGE_POLICIES,
            "range_policy",
            self.range_policy,
            f"must be one of {list(RANGE_POLICIES)}",
        )
        _positive("max_range_m", self.max_range_m)
        _non_negative("range_cut_weight", self.range_cut_weight)


@dataclass(frozen=True)
class FleetParams:
    """The fixed-wing relay aircraft, Eq. 18 and Table 2."""

    speed_m_s: float = 20.0  # v, Table 2
    tau_s: float = 1.0 / 3.0  # tau_omega, actuator lag, Table 2
    max_turn_rate_rad_s: float = 0.2  # omega_max, Table 2 (omega_min = -omega_max)
    turn_rate_step_rad_s: float = 0.1  # Delta u_omega, Table 2
    substep_s: float = 0.1  # integration sub-step inside a horizon step, PAPER-NOTES

    def __post_init__(self) -> None:
        _positive("speed_m_s", self.speed_m_s)
        _positive("tau_s", self.tau_s)
        _positive("max_turn_rate_rad_s", self.max_turn_rate_rad_s)
        _positive("turn_rate_step_rad_s", self.turn_rate_step_rad_s)
        check(
            self.turn_rate_step_rad_s <= self.max_turn_rate_rad_s + 1e-12,
            "turn_rate_step_rad_s",
            self.turn_rate_step_rad_s,
            "must not exceed max_turn_rate_rad_s",
        )
        _positive("substep_s", self.substep_s)

    @property
    def loiter_radius_m(self) -> float:
        """Radius of the tightest steady circle, v / omega_max."""
        return self.speed_m_s / self.max_turn_rate_rad_s


@dataclass(frozen=True)
class PlannerParams:
    """NMPC cost (Eqs. 26-31) and discrete GA (Eqs. 32-42), Table 2 defaults."""

    control_period_s: float = 0.5  # T_s, PAPER-NOTES
    horizon_steps_s: tuple[float, ...] = HORIZON_PRESETS_S[20]  # Table 3, 20 s row
    metric: str = "mgmc"  # J_z of Eq. 30
    p_c: float = 1000.0  # Table 2
    q_c: float | None = None  # Table 2: p_c / N when None
    r_w: float = 1.0  # Table 2
    population: int = 15  # M, Table 2
    generations: int = 15  # N_g, Table 2
    fitness_exponent: float = 1.0  # b of Eq. 34, ours (the paper does not give it)
    constraint_penalty: float = 1.0e12  # A of Eq. 35, ours: far above any J_d
    mutation_prob: float = 0.5  # Sec. 4.2.5
    final_mutation_prob: float = 0.17  # Sec. 4.2.5
    final_generations: int = 3  # "final few", PAPER-NOTES
    elitism: bool = True  # not in the paper; harmless (PAPER-NOTES)
    # Lower bound on the beta of J_mGMC in the NMPC cost (ours; 0 = the paper). With 2,
    # the worst tree link always counts, so a UAV keeps working on the network when no
    # link is above W_d instead of flying straight on (the cost is flat at beta = 0).
    min_beta: int = 0
    # Airspace (issue 11, ours; used only when the scenario has an airspace): the planned
    # separation is the scenario's horizontal_m plus this buffer (interpolation, model and
    # telemetry errors, a peer's next plan), plus give_way_m towards a lower-id peer,
    # which has the right of way (companion/control/safety.py).
    separation_buffer_m: float = 20.0
    give_way_m: float = 15.0
    # Plan consistency (ours; with an airspace and peers): a new plan's command stays
    # within this many grid levels of the latest shared plan's at every time they both
    # cover, while such a plan is safe, so that the track a peer plans around is the
    # one flown. -1: no such preference. It applies while some candidate comes within
    # replan_range_m of the separation it owes a peer; farther, no peer can be misled.
    replan_levels: int = 1
    replan_range_m: float = 300.0

    def __post_init__(self) -> None:
        _positive("control_period_s", self.control_period_s)
        check(len(self.horizon_steps_s) >= 1, "horizon_steps_s", self.horizon_steps_s,
              "must have at least one step")
        for i, dt in enumerate(self.horizon_steps_s):
            _positive(f"horizon_steps_s[{i}]", dt)
        check(self.metric in METRICS, "metric", self.metric, f"must be one of {list(METRICS)}")
        _non_negative("p_c", self.p_c)
        if self.q_c is not None:
            _non_negative("q_c", self.q_c)
        _non_negative("r_w", self.r_w)
        check(self.population >= 2, "population", self.population, "must be >= 2")
        check(self.generations >= 1, "generations", self.generations, "must be >= 1")
        _positive("fitness_exponent", self.fitness_exponent)
        _positive("constraint_penalty", self.constraint_penalty)
        for name in ("mutation_prob", "final_mutation_prob"):
            value = getattr(self, name)
            check(0.0 <= value <= 1.0, name, value, "must be a probability in [0, 1]")
        check(self.final_generations >= 0, "final_generations", self.final_generations,
              "must be >= 0")
        check(self.min_beta >= 0, "min_beta", self.min_beta, "must be >= 0")
        _non_negative("separation_buffer_m", self.separation_buffer_m)
        _non_negative("give_way_m", self.give_way_m)
        check(isinstance(self.replan_levels, int) and not isinstance(self.replan_levels, bool)
              and self.replan_levels >= -1, "replan_levels", self.replan_levels,
              "must be an integer >= -1 (-1: off)")
        _non_negative("replan_range_m", self.replan_range_m)

    @property
    def horizon_len(self) -> int:
        """N, the number of horizon steps."""
        return len(self.horizon_steps_s)

    @property
    def q_c_value(self) -> float:
        return self.p_c / self.horizon_len if self.q_c is None else self.q_c


@dataclass(frozen=True)
class TrafficParams:
    """Simulated ground vehicles and their GPS (ours; the paper gives no traffic model)."""

    speed_min_m_s: float = 2.0
    speed_max_m_s: float = 15.0
    stop_prob_per_node: float = 0.2  # chance of a stop at each road junction
    stop_duration_s: tuple[float, ...] = (2.0, 10.0)  # uniform range of a stop
    gps_rate_hz: float = 2.0
    gps_noise_m: float = 3.0  # sigma per horizontal axis
    gps_dropout_prob: float = 0.0
    gps_outlier_prob: float = 0.0
    gps_outlier_m: float = 100.0
    street_clearance_m: float = 3.0  # how far a vehicle keeps from a wall

    def __post_init__(self) -> None:
        _positive("speed_min_m_s", self.speed_min_m_s)
        check(self.speed_max_m_s >= self.speed_min_m_s, "speed_max_m_s", self.speed_max_m_s,
              "must be >= speed_min_m_s")
        check(0.0 <= self.stop_prob_per_node <= 1.0, "stop_prob_per_node",
              self.stop_prob_per_node, "must be a probability in [0, 1]")
        check(len(self.stop_duration_s) == 2 and 0 <= self.stop_duration_s[0]
              <= self.stop_duration_s[1], "stop_duration_s", self.stop_duration_s,
              "must be [min_s, max_s] with 0 <= min_s <= max_s")
        _positive("gps_rate_hz", self.gps_rate_hz)
        _non_negative("gps_noise_m", self.gps_noise_m)
        for name in ("gps_dropout_prob", "gps_outlier_prob"):
            value = getattr(self, name)
            check(0.0 <= value <= 1.0, name, value, "must be a probability in [0, 1]")
        _non_negative("gps_outlier_m", self.gps_outlier_m)
        _non_negative("street_clearance_m", self.street_clearance_m)


@dataclass(frozen=True)
class SitlParams:
    """The autopilot stand-in's defaults; each is also a MAVLink parameter."""

    guided_timeout_s: float = 3.0  # GUIDED_TIMEOUT
    failsafe_action: str = "loiter"  # on companion heartbeat loss: "loiter" or "rtl"
    heartbeat_failsafe_s: float = 5.0  # companion heartbeat loss before failsafe
    wind_enu_m_s: tuple[float, ...] = field(default=(0.0, 0.0))  # steady wind (east, north)
    rate_hz: float = 50.0  # physics rate

    def __post_init__(self) -> None:
        _positive("guided_timeout_s", self.guided_timeout_s)
        check(self.failsafe_action in ("loiter", "rtl"), "failsafe_action",
              self.failsafe_action, "must be 'loiter' or 'rtl'")
        _positive("heartbeat_failsafe_s", self.heartbeat_failsafe_s)
        check(len(self.wind_enu_m_s) == 2, "wind_enu_m_s", self.wind_enu_m_s,
              "must be [east_m_s, north_m_s]")
        check(self.rate_hz >= 50.0, "rate_hz", self.rate_hz, "must be >= 50")
