"""PX4 parameters: names, MAVLink types, defaults, ranges and units.

Two groups. The multicopter **control** parameters (src/modules/mc_pos_control,
mc_att_control, mc_rate_control), all REAL32, drive the PX4-like cascade of
:mod:`sim.px4_autopilot`. The **flight** parameters (commander, navigator, land detector,
geofence) drive the simulated vehicle's modes and failsafes (:mod:`sim.px4_commander`).

Defaults are those of **PX4 v1.15**; the real PX4 v1.15.2 SITL parameter list
(``../shared/data/px4-sitl/params_v1.15.2_sihquadx.tsv``) agrees with every one of them (a
test checks it where that file is present). Newer releases lowered MC_ROLL_P / MC_PITCH_P to
4.0 (PX4 PR 24968, June 2025). Ranges are the parameter files' @min/@max (None: unbounded).
PX4 itself stores what it is sent; the ranges are what QGroundControl enforces and what
this project checks before any upload. A real vehicle's values must be read back from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PX4_RELEASE = "v1.15"


@dataclass(frozen=True)
class Px4Param:
    """One PX4 parameter.

    Attributes:
        name: PX4 name.
        default: PX4 v1.15 default.
        minimum, maximum: the parameter file's range (None: none given).
        unit: PX4's unit.
        meaning: one line.
        mav_type: ``"REAL32"`` or ``"INT32"``, as PX4 declares it (MAV_PARAM_TYPE on the wire).
    """

    name: str
    default: float
    minimum: float | None
    maximum: float | None
    unit: str
    meaning: str
    mav_type: str = "REAL32"

    def in_range(self, value: float) -> bool:
        return (math.isfinite(value)
                and (self.minimum is None or value >= self.minimum)
                and (self.maximum is None or value <= self.maximum))

    def clamp(self, value: float) -> float:
        lo = -math.inf if self.minimum is None else self.minimum
        hi = math.inf if self.maximum is None else self.maximum
        return min(max(value, lo), hi)


_TABLE = [
    Px4Param("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", "horizontal position P"),
    Px4Param("MPC_Z_P", 1.0, 0.1, 1.5, "1/s", "vertical position P"),
    Px4Param("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "(m/s^2)/(m/s)", "horizontal velocity P"),
    Px4Param("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "(m/s^2)/(m/s)", "vertical velocity P"),
    Px4Param("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "(m/s^2)/m", "horizontal velocity I"),
    Px4Param("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "(m/s^2)/m", "vertical velocity I"),
    Px4Param("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "(m/s^2)/(m/s^2)", "horizontal velocity D"),
    Px4Param("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "(m/s^2)/(m/s^2)", "vertical velocity D"),
    Px4Param("MPC_THR_HOVER", 0.5, 0.1, 0.8, "normalized", "hover thrust"),
    Px4Param("MPC_THR_MIN", 0.12, 0.05, 1.0, "normalized", "minimum collective thrust"),
    Px4Param("MPC_THR_MAX", 1.0, 0.0, 1.0, "normalized", "maximum collective thrust"),
    Px4Param("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, "normalized", "horizontal thrust margin"),
    Px4Param("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "maximum tilt"),
    Px4Param("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "maximum horizontal velocity"),
    Px4Param("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "maximum ascent velocity"),
    Px4Param("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "maximum descent velocity"),
    Px4Param("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "roll attitude P"),
    Px4Param("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "pitch attitude P"),
    Px4Param("MC_YAW_P", 2.8, 0.0, 5.0, "1/s", "yaw attitude P"),
    Px4Param("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "-", "yaw weight in the attitude error"),
    Px4Param("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "maximum roll rate"),
    Px4Param("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "maximum pitch rate"),
    Px4Param("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "maximum yaw rate"),
    Px4Param("MC_ROLLRATE_P", 0.15, 0.01, 0.5, "1/(rad/s)", "roll rate P"),
    Px4Param("MC_ROLLRATE_I", 0.2, 0.0, None, "1/rad", "roll rate I"),
    Px4Param("MC_ROLLRATE_D", 0.003, 0.0, 0.01, "1/(rad/s^2)", "roll rate D"),
    Px4Param("MC_ROLLRATE_K", 1.0, 0.01, 5.0, "-", "roll rate global gain"),
    Px4Param("MC_RR_INT_LIM", 0.30, 0.0, None, "normalized", "roll rate integrator limit"),
    Px4Param("MC_PITCHRATE_P", 0.15, 0.01, 0.6, "1/(rad/s)", "pitch rate P"),
    Px4Param("MC_PITCHRATE_I", 0.2, 0.0, None, "1/rad", "pitch rate I"),
    Px4Param("MC_PITCHRATE_D", 0.003, 0.0, None, "1/(rad/s^2)", "pitch rate D"),
    Px4Param("MC_PITCHRATE_K", 1.0, 0.01, 5.0, "-", "pitch rate global gain"),
    Px4Param("MC_PR_INT_LIM", 0.30, 0.0, None, "normalized", "pitch rate integrator limit"),
    Px4Param("MC_YAWRATE_P", 0.2, 0.0, 0.6, "1/(rad/s)", "yaw rate P"),
    Px4Param("MC_YAWRATE_I", 0.1, 0.0, None, "1/rad", "yaw rate I"),
    Px4Param("MC_YAWRATE_D", 0.0, 0.0, None, "1/(rad/s^2)", "yaw rate D"),
    Px4Param("MC_YAWRATE_K", 1.0, 0.0, 5.0, "-", "yaw rate global gain"),
    Px4Param("MC_YR_INT_LIM", 0.30, 0.0, None, "normalized", "yaw rate integrator limit"),
]

_INT = "INT32"
_FLIGHT_TABLE = [
    Px4Param("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "offboard setpoint loss timeout"),
    Px4Param("COM_OBL_RC_ACT", 0, 0, 7, "-", "offboard loss action (0 position: hold without "
             "RC, 1 altitude, 2 manual, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm)", _INT),
    Px4Param("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", "hold this long before a failsafe action"),
    Px4Param("COM_DL_LOSS_T", 10, 5, 300, "s", "data link loss timeout", _INT),
    Px4Param("NAV_DLL_ACT", 0, 0, 6, "-", "data link loss action (0 disabled, 1 hold, 2 return, "
             "3 land, 5 terminate, 6 disarm)", _INT),
    Px4Param("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "disarm this long after landing"),
    Px4Param("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", "disarm if armed this long without "
             "taking off"),
    Px4Param("GF_ACTION", 2, 0, 5, "-", "geofence breach action (0 none, 1 warning, 2 hold, "
             "3 return, 4 terminate, 5 land)", _INT),
    Px4Param("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "geofence: horizontal distance from "
             "home (0: off)"),
    Px4Param("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "geofence: height above home (0: off)"),
    Px4Param("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", "take-off height above home"),
    Px4Param("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "m/s", "take-off climb speed"),
    Px4Param("MPC_LAND_SPEED", 0.7, 0.6, None, "m/s", "landing descent speed near the ground"),
    Px4Param("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "above this height: descend at "
             "MPC_Z_V_AUTO_DN"),
    Px4Param("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "below this height: descend at "
             "MPC_LAND_SPEED"),
    Px4Param("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "m/s", "automatic climb speed"),
    Px4Param("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", "automatic descent speed"),
    Px4Param("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "m/s", "automatic horizontal speed"),
    Px4Param("RTL_RETURN_ALT", 30.0, 0.0, 150.0, "m", "return height above home"),
    Px4Param("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "land detector trigger time"),
    Px4Param("MAV_SYS_ID", 1, 1, 250, "-", "MAVLink system id", _INT),
    Px4Param("MAV_TYPE", 2, 0, 22, "-", "MAVLink vehicle type (2 quadrotor)", _INT),
    Px4Param("SYS_AUTOSTART", 0, 0, 9999999, "-", "airframe configuration id", _INT),
]

CONTROL_PARAMETERS: tuple[str, ...] = tuple(p.name for p in _TABLE)
"""The control parameters (REAL32), the cascade's inputs."""

FLIGHT_PARAMETERS: tuple[str, ...] = tuple(p.name for p in _FLIGHT_TABLE)
"""Commander, navigator, land detector and geofence parameters of the simulated vehicle."""

PX4_PARAMETERS: dict[str, Px4Param] = {p.name: p for p in _TABLE + _FLIGHT_TABLE}

GAIN_PARAMETERS: tuple[str, ...] = (
    "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
    "MPC_Z_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC", "MC_ROLL_P", "MC_PITCH_P",
    "MC_YAW_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_PITCHRATE_P",
    "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D",
)
"""The gains that 'degraded' halves (every default gain x 0.5)."""


def px4_defaults(airframe: dict[str, float] | None = None) -> dict[str, float]:
    """PX4 v1.15 defaults with an airframe's overrides applied."""
    values = {name: p.default for name, p in PX4_PARAMETERS.items()}
    for name, value in (airframe or {}).items():
        if name not in PX4_PARAMETERS:
            raise ValueError(f"airframe sets unknown PX4 parameter {name!r}")
        values[name] = float(value)
    return values


def check_parameters(values: dict[str, float], ranges: bool = True) -> None:
    """Raise ValueError naming every unknown or non-finite parameter and, with ``ranges``,
    every value outside its range."""
    problems = []
    for name, value in values.items():
        p = PX4_PARAMETERS.get(name)
        if p is None:
            problems.append(f"{name}: not a parameter this autopilot knows")
        elif not math.isfinite(value):
            problems.append(f"{name} = {value!r} is not finite")
        elif ranges and not p.in_range(value):
            problems.append(f"{name} = {value!r} outside [{p.minimum}, {p.maximum}] {p.unit}")
    if problems:
        raise ValueError("; ".join(problems))
