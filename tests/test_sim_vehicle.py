"""The simulated PX4 vehicle's parts: parameter table and protocol, commander, vehicle model.

Reference values are real PX4 v1.15.2 SITL's (its parameter list, where ../shared is present)
and PX4's documented behaviour (mavlink_parameters.cpp, Commander, failsafe framework)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from sim.mavlink_parameters import (
    HASH_CHECK,
    INT32,
    REAL32,
    ParameterServer,
    ParameterTable,
    decode_int32,
    encode_int32,
)
from sim.px4_commander import (
    ACCEPTED,
    LAND,
    TEMPORARILY_REJECTED,
    Commander,
    Estimate,
    Mode,
    OffboardSetpoint,
)
from sim.px4_parameters import PX4_PARAMETERS, px4_defaults
from sim.vehicle_model import Setpoint, VehicleModel
from sim.vehicles import X500

PX4_SITL = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl"


def read_px4_params():
    path = PX4_SITL / "params_v1.15.2_sihquadx.tsv"
    if not path.is_file():
        pytest.skip(f"real PX4 parameter list not present ({path}); the shared data is "
                    "beside the project checkout only on the developers' machines")
    rows = {}
    for line in path.read_text().splitlines():
        if line.startswith(("#", "name\t")):
            continue
        name, kind, value, index = line.split("\t")
        rows[name] = (kind, float(value), int(index))
    return rows


# ---------------------------------------------------------------- parameter table
def test_every_default_type_and_order_matches_real_px4():
    rows = read_px4_params()
    for name, p in PX4_PARAMETERS.items():
        if name == "SYS_AUTOSTART":  # the airframe's; 10040 for SIH, 4001 for the x500
            continue
        kind, value, _ = rows[name]
        assert kind == p.mav_type, name
        assert value == pytest.approx(p.default, rel=1e-6, abs=1e-9), name
    # PX4 indexes its parameters in strcmp order of the names: so do we
    ours = ParameterTable().names
    theirs = sorted((n for n in rows if n in PX4_PARAMETERS), key=lambda n: rows[n][2])
    assert ours == theirs


def test_table_indexes_in_strcmp_order_and_stores_float32():
    t = ParameterTable({"MPC_XY_P": 0.1})
    assert t.names == sorted(t.names, key=lambda n: n.encode())
    assert t.names.index("MC_ROLLRATE_P") < t.names.index("MC_ROLL_P")  # 'R' < '_' (0x5F)
    assert t["MPC_XY_P"] == float(np.float32(0.1)) != 0.1
    assert isinstance(t["SYS_AUTOSTART"], int)


@pytest.mark.parametrize("value", [0, 1, 3, 4001, 10040, 2**31 - 1, -7])
def test_int32_travels_bytewise(value):
    f = encode_int32(value)
    assert struct.pack("<f", f) == struct.pack("<i", value)
    assert decode_int32(f) == value


class Msg:
    """A stand-in for a pymavlink PARAM_* message (only the fields the server reads)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_param_set_echoes_stored_value_and_refuses_as_px4():
    changed = []
    server = ParameterServer(ParameterTable(), on_change=lambda n, v: changed.append((n, v)))
    [echo] = server.set(Msg(param_id=b"MPC_XY_P\0\0", param_value=0.8, param_type=REAL32))
    assert echo.param_value == pytest.approx(0.8) and echo.param_type == REAL32
    assert echo.param_index == server.table.index["MPC_XY_P"]
    assert changed == [("MPC_XY_P", float(np.float32(0.8)))]
    # PX4 answers nothing to an unknown name or a wrong type, and changes nothing
    assert server.set(Msg(param_id="NO_SUCH", param_value=1.0, param_type=REAL32)) == []
    assert server.set(Msg(param_id="MPC_XY_P", param_value=1.0, param_type=INT32)) == []
    assert server.table["MPC_XY_P"] == float(np.float32(0.8))
    # INT32 only byte-wise, and echoed byte-wise
    [e] = server.set(Msg(param_id="NAV_DLL_ACT", param_value=encode_int32(3), param_type=INT32))
    assert decode_int32(e.param_value) == 3 and server.table["NAV_DLL_ACT"] == 3
    # like PX4, a NaN float is stored and echoed as it is (PX4 does not check)
    [n] = server.set(Msg(param_id="MPC_Z_P", param_value=math.nan, param_type=REAL32))
    assert math.isnan(n.param_value)


def test_refused_parameter_echoes_the_old_value():
    server = ParameterServer(ParameterTable(), refuse=("MC_PITCH_P",))
    [echo] = server.set(Msg(param_id="MC_PITCH_P", param_value=9.0, param_type=REAL32))
    assert echo.param_value == pytest.approx(6.5)
    assert server.table["MC_PITCH_P"] == pytest.approx(6.5) and server.sets_refused == 1


def test_request_list_sends_hash_first_then_every_parameter_once():
    server = ParameterServer(ParameterTable())
    server.request_list("gcs")
    sent = []
    while burst := server.pending("gcs"):
        assert len(burst) <= 20
        sent += burst
    ids = [m.param_id for m in sent]
    assert ids[0] == HASH_CHECK and sent[0].param_index == 65535
    assert ids[1:] == server.table.names
    assert [m.param_index for m in sent[1:]] == list(range(len(server.table)))
    assert {m.param_count for m in sent} == {len(server.table)}


def test_request_read_unknown_or_out_of_range_gets_no_answer():
    server = ParameterServer(ParameterTable())
    assert server.request_read(Msg(param_id="NOPE", param_index=-1)) == []
    assert server.request_read(Msg(param_id="", param_index=10_000)) == []
    [m] = server.request_read(Msg(param_id="", param_index=0))
    assert m.param_id == server.table.names[0]


def test_hash_changes_with_any_value():
    t = ParameterTable()
    h = t.hash()
    t.set("MPC_XY_P", 0.9)
    assert t.hash() != h


# ---------------------------------------------------------------- commander
def est(pos=(0.0, 0.0, 1.5), yaw=0.0):
    return Estimate(np.array(pos, float), np.zeros(3), yaw)


@pytest.fixture
def commander():
    texts = []
    c = Commander(dict(px4_defaults()), boot_s=1.0, statustext=lambda s, t: texts.append(t))
    c.texts = texts
    return c


def tick(c, t, e=None, on_ground=True, contact=10.0, airborne=0.0):
    return c.update(t, e or est(), on_ground, contact, airborne)


def test_arming_waits_for_health_then_takeoff_climbs_to_mis_takeoff_alt(commander):
    c = commander
    tick(c, 0.0)
    assert c.arm(0.0, est()) == TEMPORARILY_REJECTED  # PX4: TEMPORARILY_REJECTED, not DENIED
    assert "Arming denied" in c.texts[-1]
    tick(c, 1.0)
    assert c.s.healthy and c.arm(1.0, est()) == ACCEPTED
    c.p["MIS_TAKEOFF_ALT"] = 3.0
    assert c.takeoff(1.0, est(), None, 488.0) == ACCEPTED and c.s.mode is Mode.TAKEOFF
    assert c.s.takeoff_target_z == pytest.approx(1.5 - 3.0)
    sp = tick(c, 1.5)
    assert c.s.controller_active  # the setpoint went up: take-off starts
    assert sp.position_ned_m[2] < 1.5 and sp.velocity_ned_m_s[2] < 0
    # once the estimate is there, Hold at the take-off point
    tick(c, 10.0, est((0, 0, -1.45)), on_ground=False, contact=0.0, airborne=5.0)
    assert c.s.mode is Mode.HOLD and not c.s.landed
    assert c.s.hold_ned_m[2] == pytest.approx(-1.5)


def test_mode_changes_accepted_disarmed_rejected_armed_without_stream(commander):
    c = commander
    tick(c, 2.0)
    assert c.set_mode(2.0, est(), Mode.OFFBOARD) == ACCEPTED  # disarmed: always accepted
    c.set_mode(2.0, est(), Mode.HOLD)
    c.arm(2.0, est())
    assert c.set_mode(2.1, est(), Mode.OFFBOARD) == TEMPORARILY_REJECTED
    c.offboard_setpoint(OffboardSetpoint((0, 0, 0), None, 0.0, 2.1))
    assert c.set_mode(2.2, est(), Mode.OFFBOARD) == ACCEPTED


def airborne_offboard(c, t=5.0):
    tick(c, 2.0)
    c.arm(2.0, est())
    c.s.landed = False
    c.offboard_setpoint(OffboardSetpoint((0, 0, -1.0), None, 0.0, t))
    c.set_mode(t, est((0, 0, -1.0)), Mode.OFFBOARD)
    return est((0, 0, -1.0))


def test_offboard_loss_falls_back_to_position_hold_at_once(commander):
    c = commander
    e = airborne_offboard(c)
    tick(c, 5.5, e, on_ground=False, contact=0, airborne=3)
    assert c.s.mode is Mode.OFFBOARD
    tick(c, 6.2, e, on_ground=False, contact=0, airborne=3)  # > COM_OF_LOSS_T = 1 s
    assert c.s.mode is Mode.POSITION and "Failsafe activated" in c.texts[-1]


def test_offboard_loss_timeout_has_a_floor_for_fast_simulation():
    """A vehicle at 10x passes 0.3 wall s x 10 = 3 vehicle s: a 2.5-s gap (0.25 s of wall
    time) is no loss, 3.2 s is; PX4's COM_OF_LOSS_T still rules when it is the longer."""
    from sim.mavlink_vehicle import OFFBOARD_LOSS_MIN_WALL_S

    assert OFFBOARD_LOSS_MIN_WALL_S * 10.0 == pytest.approx(3.0)
    texts = []
    c = Commander(dict(px4_defaults()), boot_s=1.0, statustext=lambda s, t: texts.append(t),
                  offboard_loss_min_s=3.0)
    e = airborne_offboard(c)
    tick(c, 7.5, e, on_ground=False, contact=0, airborne=3)
    assert c.s.mode is Mode.OFFBOARD
    tick(c, 8.2, e, on_ground=False, contact=0, airborne=3)
    assert c.s.mode is Mode.POSITION and "Failsafe activated" in texts[-1]
    c2 = Commander(dict(px4_defaults(), COM_OF_LOSS_T=5.0), boot_s=1.0,
                   statustext=lambda s, t: None, offboard_loss_min_s=3.0)
    e = airborne_offboard(c2)
    tick(c2, 9.5, e, on_ground=False, contact=0, airborne=3)
    assert c2.s.mode is Mode.OFFBOARD


def test_link_loss_with_nav_dll_act_land_holds_then_lands(commander):
    c = commander
    c.p["NAV_DLL_ACT"] = 3
    e = airborne_offboard(c)
    c.gcs_heartbeat(5.0)
    for t in np.arange(5.0, 30.0, 0.1):  # setpoints keep coming, heartbeats do not
        c.offboard_setpoint(OffboardSetpoint((0, 0, -1.0), None, 0.0, t))
        tick(c, t, e, on_ground=False, contact=0, airborne=3)
        if c.s.mode is Mode.LAND:
            break
    assert c.s.mode is Mode.LAND
    assert t == pytest.approx(5.0 + 10.0 + 5.0, abs=0.25)  # COM_DL_LOSS_T, then COM_FAIL_ACT_T
    assert any("entering Hold for 5 seconds" in s for s in c.texts)


def test_geofence_action_hold(commander):
    c = commander
    c.p["GF_MAX_HOR_DIST"] = 5.0
    e = airborne_offboard(c)
    far = est((0, 6.0, -1.0))
    c.offboard_setpoint(OffboardSetpoint((0, 6.0, -1.0), None, 0.0, 5.1))
    tick(c, 5.1, far, on_ground=False, contact=0, airborne=3)
    assert c.s.mode is Mode.HOLD and "Maximum distance from home reached" in c.texts
    assert e is not None


def test_landing_detection_then_auto_disarm(commander):
    c = commander
    airborne_offboard(c)
    c.set_mode(6.0, est((0, 0, -1.0)), Mode.LAND)
    sp = tick(c, 6.0, est((0, 0, -1.0)), on_ground=False, contact=0, airborne=3)
    assert sp.velocity_ned_m_s[2] == pytest.approx(0.7) and sp.position_valid == (True, True,
                                                                                   False)
    tick(c, 9.0, est(), on_ground=True, contact=1.1, airborne=0)  # LNDMC_TRIG_TIME = 1 s
    assert c.s.landed and "Landing detected" in c.texts
    tick(c, 10.9, est(), on_ground=True, contact=3.0)
    assert c.s.armed
    tick(c, 11.1, est(), on_ground=True, contact=3.2)  # COM_DISARM_LAND = 2 s
    assert not c.s.armed and c.texts[-1] == "Disarmed by landing" and c.s.mode is Mode.HOLD


def test_disarm_in_air_needs_force(commander):
    c = commander
    airborne_offboard(c)
    assert c.disarm(6.0) == TEMPORARILY_REJECTED and c.s.armed
    assert c.disarm(6.0, force=True) == ACCEPTED and not c.s.armed


def test_px4_custom_modes():
    assert Mode.OFFBOARD.custom_mode == 393216
    assert Mode.HOLD.custom_mode == 50593792
    assert Mode.TAKEOFF.custom_mode == 33816576
    assert Mode.LAND.custom_mode == 100925440
    assert Mode.from_main_sub(4, 3) is Mode.HOLD and Mode.from_main_sub(4, 99) is None
    assert LAND == "land"


# ---------------------------------------------------------------- vehicle model
@pytest.fixture(scope="module")
def hovering():
    m = VehicleModel(X500, seed=0, start_ned_m=(0.0, 0.0, 1.5))
    m.set_parameters(px4_defaults(X500.px4_airframe))
    m.set_active(True)
    m.set_setpoint(Setpoint((0.0, 0.0, -1.0)))
    for _ in range(1000):
        m.advance_frame()
    return m


def test_model_stands_on_the_ground_until_it_flies():
    m = VehicleModel(X500, seed=0, start_ned_m=(1.0, 2.0, 1.5), yaw_rad=0.3)
    for _ in range(100):
        m.advance_frame()
    assert m.on_ground and np.allclose(m.truth[0:3], (1.0, 2.0, 1.5))
    assert m.time_s == pytest.approx(1.0)


def test_model_takes_off_and_holds_the_setpoint(hovering):
    assert not hovering.on_ground
    assert np.allclose(hovering.truth[0:3], (0.0, 0.0, -1.0), atol=0.05)


def test_uploaded_parameters_change_the_flight():
    def step_response(values):
        m = VehicleModel(X500, seed=1, start_ned_m=(0.0, 0.0, 0.0))
        m.set_parameters(values)
        m.set_active(True)
        m.set_setpoint(Setpoint((0.0, 0.0, -2.0)))
        for _ in range(300):
            m.advance_frame()
        m.set_setpoint(Setpoint((1.0, 0.0, -2.0)))
        xs = []
        for _ in range(150):
            m.advance_frame()
            xs.append(m.truth[0])
        return np.array(xs)

    base = px4_defaults(X500.px4_airframe)
    fast, slow = step_response(base), step_response(dict(base, MPC_XY_P=0.3))
    # 1.5 s after a 1 m step: PX4's default MPC_XY_P 0.95 is there three times as far
    assert fast[-1] > 0.6 and slow[-1] < 0.3


def test_model_velocity_only_axis_descends_at_the_commanded_speed(hovering):
    m = hovering
    m.set_setpoint(Setpoint((0.0, 0.0, -1.0), (0.0, 0.0, 0.5), 0.0, (True, True, False)))
    for _ in range(100):
        m.advance_frame()
    assert m.truth[5] == pytest.approx(0.5, abs=0.05)


# ---------------------------------------------------------------- tick record
def _recorded_hover(seed=2, frames=300, record=True, env=None):
    m = VehicleModel(X500, env, seed=seed, start_ned_m=(0.0, 0.0, 1.5))
    m.set_parameters(px4_defaults(X500.px4_airframe))
    m.record_ticks = record
    m.set_active(True)
    m.set_setpoint(Setpoint((0.0, 0.0, -1.0)))
    rows = []
    for _ in range(frames):
        m.advance_frame()
        rows.append(m.tick_samples)
    return m, np.vstack(rows)


def test_tick_record_is_off_by_default_and_changes_nothing_of_the_flight():
    from sim.vehicle_model import TICK_COLUMNS, tick_columns

    assert TICK_COLUMNS[:7] == ("t_s", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z")
    assert TICK_COLUMNS[16:] == ("thrust", "u0", "u1", "u2", "u3")
    assert len(tick_columns(6)) == 17 + 6
    off, none = _recorded_hover(record=False, frames=200)
    assert not off.record_ticks and none.shape == (0, len(TICK_COLUMNS))
    on, rows = _recorded_hover(record=True, frames=200)
    assert on.columns == TICK_COLUMNS
    assert rows.shape == (200 * 5, len(TICK_COLUMNS))  # 500 Hz rate loop, 10 ms frames
    assert np.array_equal(off.truth, on.truth) and np.array_equal(off.u, on.u)
    on.record_ticks = False
    on.advance_frame()
    assert on.tick_samples.shape == (0, len(TICK_COLUMNS))


def test_tick_record_holds_what_the_controller_used_and_asked():
    from sim.px4_autopilot import S_RATE_SP, S_TORQUE

    m, rows = _recorded_hover()
    t = rows[:, 0]
    np.testing.assert_allclose(np.diff(t), 0.002, atol=1e-12)
    assert t[-1] == pytest.approx(m.time_s - 0.002)
    last = rows[-1]
    np.testing.assert_array_equal(last[7:10], m.estimate[10:13])
    np.testing.assert_array_equal(last[10:13], m.mem[S_RATE_SP:S_RATE_SP + 3])
    np.testing.assert_array_equal(last[13:16], m.mem[S_TORQUE:S_TORQUE + 3])
    assert last[16] == m.thrust_setpoint
    np.testing.assert_array_equal(last[17:], m.motor_commands)
    assert np.all((rows[:, 17:] >= 0.0) & (rows[:, 17:] <= 1.0))


def test_tick_record_imu_is_raw_and_noisy():
    """Hovering (the last 2 s of 5): the accelerometer reads the thrust over the mass, -g
    along body z, with the modelled noise; the raw gyro jitters by the gyro noise from tick to
    tick, the filtered rates the controller used much less."""
    m, rows = _recorded_hover(frames=500)
    env = m.environment.sensors
    hover = rows[rows[:, 0] > 3.0]
    acc, gyro, rate = hover[:, 4:7], hover[:, 1:4], hover[:, 7:10]
    assert acc[:, 2].mean() == pytest.approx(-X500.gravity_m_s2, abs=0.05)
    assert np.abs(acc[:, :2].mean(axis=0)).max() < 0.05
    # x, y: the noise (tilt hardly adds); z also carries the thrust's own variation
    np.testing.assert_allclose(acc[:, :2].std(axis=0), env.accel_noise_m_s2, rtol=0.15)
    assert env.accel_noise_m_s2 < acc[:, 2].std() < 2.0 * env.accel_noise_m_s2
    # tick to tick the motion hardly changes: the raw gyro's differences are its noise's
    jitter = np.diff(gyro, axis=0).std(axis=0) / math.sqrt(2.0)
    np.testing.assert_allclose(jitter, env.gyro_noise_rad_s, rtol=0.2)
    assert np.all(np.diff(rate, axis=0).std(axis=0) < 0.8 * jitter)  # low-passed


def test_tick_record_accelerometer_on_the_ground_and_in_a_climb():
    from sim.environment import TargetEnvironment
    from sim.sensors import SensorProfile

    quiet = TargetEnvironment(sensors=SensorProfile(accel_noise_m_s2=0.0))
    m = VehicleModel(X500, quiet, seed=0, start_ned_m=(0.0, 0.0, 1.5))
    m.record_ticks = True
    m.advance_frame()
    np.testing.assert_allclose(m.tick_samples[:, 4:7],
                               [[0.0, 0.0, -X500.gravity_m_s2]] * 5, atol=1e-12)
    assert np.all(m.tick_samples[:, 10:] == 0.0)  # idle: nothing asked, no commands
    # climbing: the specific force is the true acceleration minus gravity (no noise here)
    m.set_parameters(px4_defaults(X500.px4_airframe))
    m.set_active(True)
    m.set_setpoint(Setpoint((0.0, 0.0, -3.0)))
    vz = []
    for _ in range(60):
        m.advance_frame()
        vz.append((m.time_s, m.truth[5], m.tick_samples[-1, 6]))
    vz = np.array(vz)
    acc_true = np.gradient(vz[:, 1], vz[:, 0])  # NED down
    delay = m.environment.delay_steps // 10  # frames
    lifted = slice(20, 55)
    np.testing.assert_allclose(vz[lifted, 2], (acc_true - X500.gravity_m_s2)[
        lifted.start - delay:lifted.stop - delay], atol=0.3)
