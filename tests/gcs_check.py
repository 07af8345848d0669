#!/usr/bin/env python3
"""The independent side of tests/gcs.rs.

  gcs_check.py gcs <port>    pymavlink as the ground station on udpin:127.0.0.1:<port>:
                             streams, events, the parameter protocol, saving.
  gcs_check.py signing <port> <key hex>
                             pymavlink's MAVLink 2 signing against telemetry.signing =
                             "required": without the key, with a wrong key, with the key,
                             and a replayed signed frame.
  gcs_check.py companion <port> <key hex> <sim control socket>
                             pymavlink as the ground station of `quadctl launch` (signed):
                             only component 191 of system 1, ATTITUDE at >= 50 Hz, the
                             STATUSTEXT of an arm refusal, then (the sim's script restarted
                             through its control socket) the autopilot's own "Armed"
                             relayed and a gain read and set in flight.
  gcs_check.py ulog <file>   pyulog reads a log written by the logger.

Prints one JSON object on stdout: {"checks": {name: bool}, ...}, or
{"error": "..."} when a module is missing.
"""
import json
import math
import os
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"


def fail(msg):
    print(json.dumps({"error": msg}))
    sys.exit(0)


def gcs(port):
    try:
        from pymavlink import mavutil
    except ImportError as e:
        fail(f"pymavlink is not installed ({e})")
    m = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    checks = {}
    seen = {}
    texts = []
    partial = {}

    def pump(until, timeout):
        """Reads messages until until(msg) is true or timeout; keeps the last of each type."""
        end = time.time() + timeout
        while time.time() < end:
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "BAD_DATA":
                seen["BAD_DATA"] = seen.get("BAD_DATA", 0) + 1
                continue
            seen[t] = msg
            if t == "STATUSTEXT":
                # MAVLink 2 chunks (id != 0): the last one is shorter than 50
                if msg.id == 0:
                    texts.append(msg.text)
                else:
                    partial.setdefault(msg.id, []).append(msg.text)
                    if len(msg.text) < 50:
                        texts.append("".join(partial.pop(msg.id)))
            if until(msg):
                return msg
        return None

    hb = pump(lambda x: x.get_type() == "HEARTBEAT", 10)
    # like QGroundControl: our own heartbeat (the vehicle then tells its state)
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    checks["heartbeat"] = hb is not None
    if hb is None:
        print(json.dumps({"checks": checks}))
        return
    checks["heartbeat_is_a_quadrotor_with_a_generic_autopilot"] = (
        hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_GENERIC
        and hb.get_srcSystem() == 1
        and hb.get_srcComponent() == 1
        and hb.mavlink_version == 3
    )
    # streams for a while (and the logger's loss report, sent once a second)
    pump(lambda x: False, 1.6)
    for t in ["ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "SERVO_OUTPUT_RAW", "HIGHRES_IMU"]:
        checks[f"stream_{t}"] = t in seen
    checks["no_bad_data"] = "BAD_DATA" not in seen
    a = seen.get("ATTITUDE")
    q = seen.get("ATTITUDE_QUATERNION")
    if a and q:
        # the test publishes a vehicle at rest rolled by 10°
        checks["attitude_roll_is_10_deg"] = abs(math.degrees(a.roll) - 10.0) < 1.0
        n = math.sqrt(q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2)
        roll_q = math.atan2(2 * (q.q1 * q.q2 + q.q3 * q.q4), 1 - 2 * (q.q2**2 + q.q3**2))
        checks["quaternion_is_unit_and_agrees"] = abs(n - 1) < 1e-4 and abs(roll_q - a.roll) < 1e-3
    t = seen.get("ATTITUDE_TARGET")
    if t:
        n = math.sqrt(sum(v * v for v in t.q))
        checks["attitude_target_unit_q_and_thrust_in_0_1"] = abs(n - 1) < 1e-4 and 0.0 <= t.thrust <= 1.0
    s = seen.get("SERVO_OUTPUT_RAW")
    if s:
        checks["servo_output_is_the_published_pwm"] = [s.servo1_raw, s.servo2_raw, s.servo3_raw, s.servo4_raw] == [1234, 1300, 1400, 1500]
    h = seen.get("HIGHRES_IMU")
    if h:
        checks["highres_imu_is_the_published_accel"] = abs(math.hypot(h.yacc, h.zacc) - 9.81) < 1e-3 and h.fields_updated & 0x3F == 0x3F
    checks["event_controller_reported"] = any("Controller: PD-like" in x for x in texts)
    checks["logger_loss_reported"] = any("Logger lost 8 KiB" in x for x in texts)

    # the whole list: every index once, one count
    m.mav.param_request_list_send(1, 0)
    values = {}
    counts = set()
    end = time.time() + 5
    while time.time() < end:
        msg = pump(lambda x: x.get_type() == "PARAM_VALUE", end - time.time())
        if msg is None:
            break
        values[msg.param_index] = msg
        counts.add(msg.param_count)
        if len(values) == msg.param_count:
            break
    count = counts.pop() if len(counts) == 1 else -1
    checks["list_has_one_count"] = count > 0
    checks["list_has_every_index_once"] = sorted(values) == list(range(count))
    names = [values[i].param_id for i in sorted(values)]
    checks["names_unique_and_short"] = len(set(names)) == len(names) and all(len(n) <= 16 for n in names)
    checks["all_real32"] = all(v.param_type == mavutil.mavlink.MAV_PARAM_TYPE_REAL32 for v in values.values())
    by_name = {v.param_id: v for v in values.values()}
    # config/default.toml: α = 5.5 (README; (6.11) has 4.5), (4.18), nested k
    checks["shipped_values_listed"] = (
        abs(by_name["ATT_PD_ALPHA"].param_value - 5.5) < 1e-6
        and abs(by_name["OBS_K3"].param_value - 0.025) < 1e-7
        and abs(by_name["ATT_NST_K"].param_value - 18.0) < 1e-6
    )

    def read(name=None, index=-1):
        m.mav.param_request_read_send(1, 1, (name or "").encode(), index)
        return pump(lambda x: x.get_type() == "PARAM_VALUE" and (x.param_id == name if name else x.param_index == index), 3)

    r = read("OBS_K3")
    checks["read_by_name"] = r is not None and r.param_index == by_name["OBS_K3"].param_index
    r = read(index=0)
    checks["read_by_index"] = r is not None and r.param_id == names[0]

    def set_param(name, value):
        t0 = time.time()
        m.mav.param_set_send(1, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        r = pump(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == name, 3)
        return r, (time.time() - t0) * 1e3

    rtts = []
    r, rtt = set_param("ATT_PD_ALPHA", 9.0)
    rtts.append(rtt)
    checks["set_accepted"] = r is not None and abs(r.param_value - 9.0) < 1e-6
    before = len(texts)
    r, rtt = set_param("ATT_PD_ALPHA", -5.0)
    rtts.append(rtt)
    checks["out_of_range_answers_the_old_value"] = r is not None and abs(r.param_value - 9.0) < 1e-6
    pump(lambda x: any("refused" in s for s in texts[before:]), 2)
    refusal = " ".join(texts[before:])
    checks["refusal_says_why"] = "refused" in refusal and "controller.pd.alpha" in refusal
    r, rtt = set_param("OBS_K1", 1.2)
    rtts.append(rtt)
    checks["observer_gain_accepted"] = r is not None and abs(r.param_value - 1.2) < 1e-6
    r, rtt = set_param("OBS_K4", 0.05)
    checks["k3_gt_k4_enforced"] = r is not None and abs(r.param_value - 0.01) < 1e-7
    r, _ = set_param("CFG_SAVE", 1.0)
    pump(lambda x: any("saved to" in s for s in texts), 2)
    checks["save_answers_0_and_reports"] = r is not None and r.param_value == 0.0 and any("saved to" in x for x in texts)

    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = pump(lambda x: x.get_type() == "COMMAND_ACK" and x.command == mavutil.mavlink.MAV_CMD_PREFLIGHT_STORAGE, 3)
    checks["preflight_storage_accepted"] = ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED and ack.target_system == 255
    m.mav.command_long_send(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = pump(lambda x: x.get_type() == "COMMAND_ACK" and x.command == 520, 3)
    checks["unknown_command_unsupported"] = ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    m.mav.mission_request_list_send(1, 1)
    mc = pump(lambda x: x.get_type() == "MISSION_COUNT", 3)
    checks["no_mission"] = mc is not None and mc.count == 0
    print(json.dumps({"checks": checks, "param_count": count, "set_rtt_ms": rtts, "texts": texts}))


def signing(port, keyhex):
    try:
        from pymavlink import mavutil
    except ImportError as e:
        fail(f"pymavlink is not installed ({e})")
    real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
    m = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    checks = {}

    def pump(until, timeout):
        end = time.time() + timeout
        while time.time() < end:
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() != "BAD_DATA" and until(msg):
                return msg
        return None

    def alpha(value=None):
        return lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "ATT_PD_ALPHA" and (
            value is None or abs(x.param_value - value) < 1e-6
        )

    hb = pump(lambda x: x.get_type() == "HEARTBEAT", 10)
    checks["heartbeat"] = hb is not None
    if hb is None:
        print(json.dumps({"checks": checks}))
        return
    # 1. no key: unsigned frames
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    m.mav.param_set_send(1, 1, b"ATT_PD_ALPHA", 0.0, real32)
    checks["unsigned_set_unanswered"] = pump(alpha(), 1.5) is None
    m.mav.param_request_read_send(1, 1, b"ATT_PD_ALPHA", -1)
    checks["unsigned_read_unanswered"] = pump(alpha(), 1.0) is None
    # 2. a wrong key
    m.setup_signing(bytes(range(32)), sign_outgoing=True, link_id=3)
    m.mav.param_set_send(1, 1, b"ATT_PD_ALPHA", 0.0, real32)
    checks["wrong_key_set_unanswered"] = pump(alpha(), 1.5) is None
    # 3. the key: the vehicle's frames check out, the value was not changed
    m.setup_signing(bytes.fromhex(keyhex), sign_outgoing=True, link_id=1)
    m.mav.param_request_read_send(1, 1, b"ATT_PD_ALPHA", -1)
    r = pump(alpha(), 3)
    checks["value_unchanged_without_the_key"] = r is not None and abs(r.param_value - 5.5) < 1e-6
    checks["vehicle_frames_signed_with_the_key"] = r is not None and r.get_signed() and m.mav.signing.goodsig_count > 0
    m.mav.param_set_send(1, 1, b"ATT_PD_ALPHA", 7.0, real32)
    checks["signed_set_accepted"] = pump(alpha(7.0), 3) is not None
    # 4. a replay: a signed frame captured on the way, sent again later
    captured = m.mav.param_set_encode(1, 1, b"ATT_PD_ALPHA", 3.0, real32).pack(m.mav)
    m.write(captured)
    checks["captured_frame_accepted_once"] = pump(alpha(3.0), 3) is not None
    m.mav.param_set_send(1, 1, b"ATT_PD_ALPHA", 7.5, real32)
    checks["next_set_accepted"] = pump(alpha(7.5), 3) is not None
    m.write(captured)
    checks["replayed_frame_unanswered"] = pump(alpha(3.0), 1.5) is None
    m.mav.param_request_read_send(1, 1, b"ATT_PD_ALPHA", -1)
    r = pump(alpha(), 3)
    checks["replay_left_the_value"] = r is not None and abs(r.param_value - 7.5) < 1e-6
    print(json.dumps({"checks": checks, "good_signatures": m.mav.signing.goodsig_count}))


def companion(port, keyhex, sim_socket):
    try:
        from pymavlink import mavutil
    except ImportError as e:
        fail(f"pymavlink is not installed ({e})")
    import socket
    m = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    m.setup_signing(bytes.fromhex(keyhex), sign_outgoing=True, link_id=1)
    checks = {}
    senders = set()
    heartbeat_types = set()
    attitude_times = []
    texts = []
    armed = [False]

    def pump(until, timeout):
        end = time.time() + timeout
        while time.time() < end:
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            senders.add((msg.get_srcSystem(), msg.get_srcComponent()))
            t = msg.get_type()
            if t == "HEARTBEAT":
                heartbeat_types.add(msg.type)
                armed[0] = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif t == "ATTITUDE":
                attitude_times.append(time.time())
            elif t == "STATUSTEXT":
                texts.append(msg.text)
            if until(msg):
                return msg
        return None

    hb = pump(lambda x: x.get_type() == "HEARTBEAT", 20)
    checks["heartbeat"] = hb is not None
    if hb is None:
        print(json.dumps({"checks": checks}))
        return
    m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    # the script's arm switch went on before the stack was up: it refuses
    # until the switch is cycled, and says so every 5 s
    refusal = "Arming needs the arm switch off, then on"
    pump(lambda x: x.get_type() == "STATUSTEXT" and refusal in x.text, 12)
    checks["arm_refusal_statustext"] = any(refusal in t for t in texts)
    del attitude_times[:]
    pump(lambda x: False, 3)
    span = attitude_times[-1] - attitude_times[0] if len(attitude_times) > 1 else 0
    rate = (len(attitude_times) - 1) / span if span > 0 else 0
    checks["attitude_at_50_hz"] = rate >= 49.0
    # the pilot cycles the switch: the script from its start (off, then on at 2 s)
    socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM).sendto(
        b'{"cmd":"skip_script","to_s":0}', sim_socket
    )
    pump(lambda x: armed[0], 15)
    checks["armed"] = armed[0]
    # in flight: the script's take-off ends at 7 s, the hover lasts to 17 s
    pump(lambda x: False, 6)
    real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32

    def param(name, value=None):
        if value is None:
            m.mav.param_request_read_send(1, 191, name.encode(), -1)
        else:
            m.mav.param_set_send(1, 191, name.encode(), value, real32)
        return pump(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == name and (
            value is None or abs(x.param_value - value) < 1e-6), 3)

    r = param("ATT_PD_ALPHA")
    checks["gain_read"] = r is not None and r.get_signed()
    old = r.param_value if r else 5.5
    new = round(old * 1.2, 3)
    r = param("ATT_PD_ALPHA", new)
    checks["gain_set_in_flight"] = r is not None and armed[0]
    r = param("ATT_PD_ALPHA")
    checks["gain_reads_back"] = r is not None and abs(r.param_value - new) < 1e-6
    # the autopilot's own words (the simulated Pixhawk's "Armed"), relayed by
    # the companion from what ingest heard on the serial line
    checks["autopilot_texts_relayed"] = any(t.startswith("autopilot: Armed") for t in texts)
    checks["only_component_191_of_system_1"] = senders == {(1, 191)}
    checks["onboard_controller_heartbeat"] = heartbeat_types == {mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER}
    checks["every_frame_signed"] = m.mav.signing.goodsig_count > 0 and m.mav.signing.badsig_count == 0
    print(json.dumps({"checks": checks, "attitude_hz": rate, "old": old, "new": new,
                      "senders": sorted(senders), "texts": texts[:20]}))


def ulog(path):
    try:
        from pyulog import ULog
    except ImportError as e:
        fail(f"pyulog is not installed ({e})")
    u = ULog(path)
    out = {
        "start": u.start_timestamp,
        "info": {k: v for k, v in u.msg_info_dict.items() if isinstance(v, (str, int, float))},
        "initial_params": u.initial_parameters,
        "changed_params": [[t, n, v] for (t, n, v) in u.changed_parameters],
        "messages": [[m.log_level, m.timestamp, m.message] for m in u.logged_messages],
        "dropouts": [d.duration for d in u.dropouts],
        "topics": {},
    }
    wanted = {
        "imu": ["timestamp", "imu_seq", "gyro_rad_s[0]", "accel_m_s2[2]"],
        "rc": ["timestamp", "channels_us[2]"],
        "attitude": ["timestamp", "q[1]", "euler_rad[0]"],
        "control": ["timestamp", "torque_nm[0]", "flags"],
        "actuator": ["timestamp", "pwm_us[2]", "motor_rad_s[3]"],
        "truth": ["timestamp", "position_m[2]"],
        "params": ["timestamp", "revision", "pd_alpha"],
        "vehicle_attitude": ["timestamp", "q[0]"],
        "actuator_outputs": ["timestamp", "output[2]"],
    }
    for d in u.data_list:
        cols = {}
        # as the bits of each double: JSON decimals need not round-trip exactly
        for c in wanted.get(d.name, ["timestamp"]):
            cols[c] = [struct.unpack("<Q", struct.pack("<d", float(x)))[0] for x in d.data[c]]
        out["topics"][d.name] = {"rows": len(d.data["timestamp"]), "columns": cols}
    print(json.dumps(out))


if __name__ == "__main__":
    if not (len(sys.argv) == 3 and sys.argv[1] in ("gcs", "ulog") or len(sys.argv) == 4 and sys.argv[1] == "signing"
            or len(sys.argv) == 5 and sys.argv[1] == "companion"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    if sys.argv[1] == "gcs":
        gcs(int(sys.argv[2]))
    elif sys.argv[1] == "signing":
        signing(int(sys.argv[2]), sys.argv[3])
    elif sys.argv[1] == "companion":
        companion(int(sys.argv[2]), sys.argv[3], sys.argv[4])
    else:
        ulog(sys.argv[2])
