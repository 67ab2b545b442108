"""The parameter sets of the two profiles, under the autopilots' own names and defaults.

ArduPlane (`ardupilot_specs`), with the source each default was read from:

    AIRSPEED_CRUISE  cruise airspeed (ArduPlane 4.5+ name; TRIM_ARSPD_CM before)
    ROLL_LIMIT_DEG   bank limit (4.5+ name; LIM_ROLL_CD before); the stand-in's turn-rate
                     limit is omega_max = g tan(ROLL_LIMIT_DEG) / v (Eq. 19), and the default
                     is the bank of the scenario's fleet.max_turn_rate_rad_s
    RLL2SRV_TCONST   roll time constant: the bank, hence the turn rate, follows its demand
                     with this lag (Eq. 18's tau_omega; default fleet.tau_s)
    FS_GCS_ENABL     GCS failsafe, default 0 = off       (ArduPlane/Parameters.cpp)
    FS_LONG_TIMEOUT  5 s                                 (ArduPlane/Parameters.cpp)
    FS_LONG_ACTN     0 continue, 1 RTL                   (ArduPlane/Parameters.cpp, events.cpp)
    GUIDED_TIMEOUT   3 s; absent in release 4.5, which hard-codes 3 s
                     (ArduPlane/mode_guided.cpp)
    MAV_GCS_SYSID    255, the GCS system id (SYSID_MYGCS in release 4.5)
    FENCE_*          AC_Fence defaults for Plane (libraries/AC_Fence/AC_Fence.cpp):
                     ENABLE 0, TYPE 4 (polygon), ACTION 1 (RTL), ALT_MAX 100, ALT_MIN -10,
                     RADIUS 300, MARGIN 2, RET_ALT 0, RET_RALLY 0, AUTOENABLE 0, OPTIONS 1
    SIM_WIND_SPD/DIR ArduPilot SITL's steady wind (default from sitl.wind_enu_m_s)
    SYSID_THISMAV    the system id (read-only here)

PX4 (`px4_specs`): FW_AIRSPD_TRIM, FW_R_LIM (50 deg, PX4's default), FW_R_TC, FW_P_TC,
FW_P_LIM_MAX/MIN, FW_THR_TRIM, FW_T_CLMB_MAX, NAV_LOITER_RAD, COM_OF_LOSS_T (1 s),
COM_OBL_RC_ACT (0), NAV_RCL_ACT (2), NAV_DLL_ACT (0), COM_DL_LOSS_T (10 s), GF_ACTION (2, Hold),
GF_MAX_HOR_DIST and GF_MAX_VER_DIST (0, off), MAV_SYS_ID (read-only) and the stand-in's
SIM_WIND_SPD/DIR. PX4's integers are INT32 and travel bytewise.
"""

from __future__ import annotations

import math

from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2
from protocol.params import FleetParams, SitlParams
from sitl_sim.autopilot.parameters import (
    INT8,
    INT16,
    INT32,
    REAL32,
    ParamSpec,
    choices,
    value_range,
    wind_speed_dir_from_enu,
)

__all__ = ["PROFILES", "ARDUPILOT_RELEASES", "PX4_RELEASES", "ardupilot_specs", "px4_specs",
           "bank_limit_deg", "turn_rate_limit_rad_s"]

PROFILES = ("ardupilot", "px4")
ARDUPILOT_RELEASES = ("master", "4.5")  # master: GUIDED_TIMEOUT and MAV_GCS_SYSID exist
PX4_RELEASES = ("main", "1.16")  # main: after PR #27627; 1.16: before it


def bank_limit_deg(fleet: FleetParams) -> float:
    """The bank of the fleet's turn-rate limit at its speed: atan(v omega_max / g)."""
    return math.degrees(math.atan(fleet.speed_m_s * fleet.max_turn_rate_rad_s
                                  / STANDARD_GRAVITY_M_S2))


def turn_rate_limit_rad_s(bank_deg: float, airspeed_m_s: float) -> float:
    """omega_max = g tan(phi_max) / v of a bank limit (Eq. 19's limit)."""
    return STANDARD_GRAVITY_M_S2 * math.tan(math.radians(bank_deg)) / airspeed_m_s


def _wind(sitl: SitlParams) -> tuple[ParamSpec, ParamSpec]:
    speed, from_deg = wind_speed_dir_from_enu(sitl.wind_enu_m_s)
    return (ParamSpec("SIM_WIND_DIR", REAL32, from_deg,
                      "steady wind, compass direction it comes from (deg)", value_range(0, 360)),
            ParamSpec("SIM_WIND_SPD", REAL32, speed, "steady wind speed (m/s)",
                      value_range(0.0, 50.0)))


def ardupilot_specs(system_id: int, fleet: FleetParams, sitl: SitlParams,
                    release: str = "master") -> tuple[ParamSpec, ...]:
    """ArduPlane's parameters (module docstring), defaults from the scenario where they
    describe the airframe."""
    if release not in ARDUPILOT_RELEASES:
        raise ValueError(f"release: must be one of {ARDUPILOT_RELEASES}, got {release!r}")
    gcs_sysid = "MAV_GCS_SYSID" if release == "master" else "SYSID_MYGCS"
    specs = [
        ParamSpec("AIRSPEED_CRUISE", REAL32, fleet.speed_m_s, "cruise airspeed v (m/s)",
                  value_range(0.0, 100.0, lo_open=True)),
        ParamSpec("ROLL_LIMIT_DEG", REAL32, bank_limit_deg(fleet),
                  "bank limit (deg); turn-rate limit g tan(limit) / v", value_range(0, 85, True)),
        ParamSpec("RLL2SRV_TCONST", REAL32, fleet.tau_s,
                  "roll time constant (s): the turn rate's lag tau_omega (Eq. 18)",
                  value_range(0.0, 10.0, lo_open=True)),
        ParamSpec("FS_GCS_ENABL", INT8, 0.0,
                  "GCS failsafe: 0 off, 1 heartbeat, 2 heartbeat and RSSI, 3 in AUTO only",
                  choices(0, 1, 2, 3)),
        ParamSpec("FS_LONG_TIMEOUT", REAL32, sitl.heartbeat_failsafe_s,
                  "long failsafe timeout (s)", value_range(1.0, 300.0)),
        ParamSpec("FS_LONG_ACTN", INT8, 1.0 if sitl.failsafe_action == "rtl" else 0.0,
                  "long failsafe action: 0 continue, 1 RTL", choices(0, 1)),
        ParamSpec(gcs_sysid, INT16, 255.0, "system id of the ground station",
                  value_range(1, 255)),
        ParamSpec("SYSID_THISMAV", INT16, float(system_id), "MAVLink system id (read-only)",
                  value_range(1.0, 255.0), read_only=True),
        ParamSpec("FENCE_ENABLE", INT8, 0.0, "geofence: 0 off, 1 on", choices(0, 1)),
        ParamSpec("FENCE_TYPE", INT8, 4.0,
                  "fence types: 1 max alt, 2 circle, 4 polygons, 8 min alt (bitmask)",
                  value_range(0, 15)),
        ParamSpec("FENCE_ACTION", INT8, 1.0,
                  "breach action: 0 report, 1 RTL, 6 GUIDED, 7 GUIDED throttle pass, 8 AUTOLAND "
                  "or RTL", choices(0, 1, 6, 7, 8)),
        # ArduPilot documents 10..1000 and -100..100 but, like any parameter, takes what
        # a PARAM_SET sends; the stand-in takes any height a scenario's band can need.
        ParamSpec("FENCE_ALT_MAX", REAL32, 100.0, "fence ceiling above home (m)",
                  value_range(0.0, 10000.0, lo_open=True)),
        ParamSpec("FENCE_ALT_MIN", REAL32, -10.0, "fence floor above home (m)",
                  value_range(-100.0, 10000.0)),
        ParamSpec("FENCE_RADIUS", REAL32, 300.0, "circle fence radius about home (m)",
                  value_range(30.0, 10000.0)),
        ParamSpec("FENCE_MARGIN", REAL32, 2.0, "fence margin (m)", value_range(1.0, 10.0)),
        ParamSpec("FENCE_RET_ALT", REAL32, 0.0, "return altitude on a GUIDED breach action (m)",
                  value_range(0.0, 32767.0)),
        ParamSpec("FENCE_RET_RALLY", INT8, 0.0, "return to: 0 fence return point, 1 rally",
                  choices(0, 1)),
        ParamSpec("FENCE_AUTOENABLE", INT8, 0.0, "auto-enable (not simulated: 0 only)",
                  choices(0)),
        ParamSpec("FENCE_OPTIONS", INT16, 1.0,
                  "bit 0 no mode change while breached, bit 1 union of inclusions",
                  value_range(0, 7)),
        *_wind(sitl),
    ]
    if release == "master":
        specs.append(ParamSpec("GUIDED_TIMEOUT", REAL32, sitl.guided_timeout_s,
                               "GUIDED: external attitude commands lapse after this (s)",
                               value_range(0.0, 3600.0, lo_open=True)))
    return tuple(specs)


def px4_specs(system_id: int, fleet: FleetParams, sitl: SitlParams, *,
              thrust_trim: float) -> tuple[ParamSpec, ...]:
    """PX4 fixed-wing parameters (module docstring)."""
    return (
        ParamSpec("FW_AIRSPD_TRIM", REAL32, fleet.speed_m_s, "trim (cruise) airspeed (m/s)",
                  value_range(0.5, 100.0)),
        ParamSpec("FW_R_LIM", REAL32, 50.0, "roll limit in offboard attitude control (deg)",
                  value_range(35.0, 85.0)),
        ParamSpec("FW_R_TC", REAL32, fleet.tau_s, "roll time constant (s)",
                  value_range(0.05, 10.0)),
        ParamSpec("FW_P_TC", REAL32, 0.4, "pitch time constant (s)", value_range(0.05, 10.0)),
        ParamSpec("FW_P_LIM_MAX", REAL32, 30.0, "pitch up limit (deg)", value_range(0.0, 60.0)),
        ParamSpec("FW_P_LIM_MIN", REAL32, -30.0, "pitch down limit (deg)",
                  value_range(-60.0, 0.0)),
        ParamSpec("FW_THR_TRIM", REAL32, thrust_trim, "thrust of level flight at trim speed",
                  value_range(0.05, 1.0)),
        ParamSpec("FW_T_CLMB_MAX", REAL32, 5.0, "maximum climb rate (m/s)",
                  value_range(0.5, 15.0)),
        ParamSpec("NAV_LOITER_RAD", REAL32, fleet.speed_m_s / fleet.max_turn_rate_rad_s,
                  "loiter radius (m)", value_range(25.0, 1000.0)),
        ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, "offboard signal loss timeout (s)",
                  value_range(0.0, 60.0)),
        ParamSpec("COM_OBL_RC_ACT", INT32, 0.0,
                  "offboard loss action: 0 position, 1 altitude, 2 stabilized (all need RC: "
                  "NAV_RCL_ACT without), 3 return, 5 hold", choices(0, 1, 2, 3, 5)),
        ParamSpec("NAV_RCL_ACT", INT32, 2.0, "RC loss action: 1 hold, 2 return",
                  choices(1, 2)),
        ParamSpec("NAV_DLL_ACT", INT32, 0.0, "data link loss action: 0 off, 1 hold, 2 return",
                  choices(0, 1, 2)),
        ParamSpec("COM_DL_LOSS_T", INT32, 10.0, "data link loss timeout (s)",
                  value_range(5, 300)),
        ParamSpec("GF_ACTION", INT32, 2.0,
                  "geofence action: 0 none, 1 warning, 2 hold, 3 return", choices(0, 1, 2, 3)),
        ParamSpec("GF_MAX_HOR_DIST", REAL32, 0.0, "max horizontal distance from home (m), 0 off",
                  value_range(0.0, 10000.0)),
        ParamSpec("GF_MAX_VER_DIST", REAL32, 0.0, "max height above home (m), 0 off",
                  value_range(0.0, 10000.0)),
        ParamSpec("MAV_SYS_ID", INT32, float(system_id), "MAVLink system id (read-only)",
                  value_range(1.0, 255.0), read_only=True),
        *_wind(sitl),
    )
