#!/usr/bin/env python3
"""Talks to the simulated Pixhawk with pymavlink, an independent MAVLink
implementation, and reports what it saw as one JSON object on stdout.

usage: pymavlink_check.py <device-or-udp-url> [baud]
  serial: /dev/pts/N 921600          udp: udpin:127.0.0.1:PORT
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
try:
    from pymavlink import mavutil
except Exception as e:  # noqa: BLE001 - report any import failure
    print(json.dumps({"error": f"pymavlink is not importable: {e}"}))
    sys.exit(3)

dev = sys.argv[1]
baud = int(sys.argv[2]) if len(sys.argv) > 2 else 921600
m = mavutil.mavlink_connection(dev, baud=baud, source_system=255, source_component=190, dialect="common")
MAV = mavutil.mavlink
result = {"checks": {}, "counts": {}, "notes": []}


def check(name, ok, detail=""):
    result["checks"][name] = bool(ok)
    if detail:
        result["notes"].append(f"{name}: {detail}")


# Motors at minimum (the vehicle stays on the ground) until the read-back test.
COMMAND = [-1.0, -1.0, -1.0, -1.0, 0, 0, 0, 0]
commanding = True
next_command = 0.0


def collect(seconds, types=None):
    """Receives for `seconds`; meanwhile streams the motor command at 50 Hz
    (PX4 offboard needs a steady stream) while `commanding`."""
    global next_command
    out = []
    end = time.time() + seconds
    while time.time() < end:
        now = time.time()
        if commanding and now >= next_command:
            m.mav.set_actuator_control_target_send(int(now * 1e6), 0, 1, 1, COMMAND)
            next_command = now + 0.02
        try:
            msg = m.recv_match(blocking=True, timeout=0.05)
        except Exception as e:  # noqa: BLE001 - the sim went away: report it
            result["checks"]["link_stayed_up"] = False
            result["notes"].append(f"link: {e}")
            return out
        if msg is None:
            continue
        t = msg.get_type()
        if t == "BAD_DATA":
            result["counts"]["BAD_DATA"] = result["counts"].get("BAD_DATA", 0) + 1
            continue
        result["counts"][t] = result["counts"].get(t, 0) + 1
        if types is None or t in types:
            out.append((time.time(), msg))
    return out


def rate_hz(msgs, stamp):
    """Messages per second of the sender's own clock (`stamp` in seconds):
    a stall of this machine pauses the sim and this reader alike, so a rate
    by the wall clock would count the pause as missing frames."""
    if len(msgs) < 2:
        return 0.0
    span = stamp(msgs[-1]) - stamp(msgs[0])
    return (len(msgs) - 1) / span if span > 0 else float("inf")


def imu_time(x):
    return x.time_usec * 1e-6


def heartbeat():
    m.mav.heartbeat_send(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)


# A udpin connection learns the sim's address from the first packet it gets.
heartbeat()
# Like PX4, HIGHRES_IMU starts slow ([autopilot] imu_default_rate_hz = 50)
# until the companion asks for its rate with SET_MESSAGE_INTERVAL.
slow = [x for _, x in collect(1.0, {"HIGHRES_IMU"})]
check("highres_imu_default_rate", len(slow) >= 10 and 35 <= rate_hz(slow, imu_time) <= 65, f"{len(slow)} in 1 s before the request, {rate_hz(slow, imu_time):.1f} Hz by time_usec")
m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 105, 1000, 0, 0, 0, 0, 0)
collect(0.1)
msgs = collect(1.5)
hb = [x for _, x in msgs if x.get_type() == "HEARTBEAT"]
imu = [x for _, x in msgs if x.get_type() == "HIGHRES_IMU"]
rc = [x for _, x in msgs if x.get_type() == "RC_CHANNELS"]
servo = [x for _, x in msgs if x.get_type() == "SERVO_OUTPUT_RAW"]
check("heartbeat_px4_quadrotor", hb and all(h.autopilot == MAV.MAV_AUTOPILOT_PX4 and h.type == MAV.MAV_TYPE_QUADROTOR for h in hb))
check("highres_imu_rate", len(imu) > 300 and rate_hz(imu, imu_time) > 900, f"{len(imu)} in 1.5 s, {rate_hz(imu, imu_time):.0f} Hz by time_usec")
times = [x.time_usec for x in imu]
check("highres_imu_time_usec_increasing", all(b > a for a, b in zip(times, times[1:])))
check("highres_imu_fields_updated", imu and all(x.fields_updated & 0x3F == 0x3F for x in imu) and any(x.fields_updated & 0x1C0 == 0x1C0 for x in imu) and any(x.fields_updated & 0x1C0 == 0 for x in imu))
check("highres_imu_at_rest", imu and abs(sum(x.zacc for x in imu) / len(imu) + 9.81) < 0.5)
check("rc_channels_50hz", len(rc) >= 20 and 40 <= rate_hz(rc, lambda x: x.time_boot_ms * 1e-3) <= 60, f"{len(rc)} in 1.5 s, {rate_hz(rc, lambda x: x.time_boot_ms * 1e-3):.1f} Hz by time_boot_ms")
check("rc_channels_table_5_1", rc and all(955 <= x.chan1_raw <= 2045 and 971 <= x.chan3_raw <= 2062 for x in rc))
check("servo_output_raw", len(servo) > 30)

# SET_MESSAGE_INTERVAL: HIGHRES_IMU at 100 Hz.
m.mav.command_long_send(1, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 105, 10000, 0, 0, 0, 0, 0)
acks = collect(0.3, {"COMMAND_ACK"})
check("set_message_interval_ack", any(a.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL and a.result == MAV.MAV_RESULT_ACCEPTED for _, a in acks))
imu2 = [x for _, x in collect(1.0, {"HIGHRES_IMU"})]
check("set_message_interval_applied", len(imu2) >= 20 and 80 <= rate_hz(imu2, imu_time) <= 120, f"{len(imu2)} in 1 s at 100 Hz, {rate_hz(imu2, imu_time):.1f} Hz by time_usec")

# TIMESYNC
m.mav.timesync_send(0, 123456789)
ts = [x for _, x in collect(0.3, {"TIMESYNC"})]
check("timesync_answered", any(x.ts1 == 123456789 and x.tc1 != 0 for x in ts))

# Disarm, arm, command the motors, read them back.
m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
collect(0.2)
m.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
arming = collect(0.3)
got = arming
check("arm_ack", any(x.get_type() == "COMMAND_ACK" and x.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and x.result == MAV.MAV_RESULT_ACCEPTED for _, x in got))
COMMAND[:4] = [0.2] * 4  # → 971 + 0.6·1091 = 1626 µs
got = collect(0.3)
servo = [x for _, x in got if x.get_type() == "SERVO_OUTPUT_RAW"]
armed_hb = [x for _, x in got if x.get_type() == "HEARTBEAT" and x.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED]
texts = [x.text for _, x in arming if x.get_type() == "STATUSTEXT"]
check("servo_output_follows_command", servo and abs(servo[-1].servo1_raw - 1626) <= 1, f"{[s.servo1_raw for s in servo[-3:]]}")
check("statustext_armed", any("Armed" in t for t in texts), f"{texts}")
# Stop commanding: PX4's COM_OF_LOSS_T (1 s) then the failsafe is announced.
commanding = False
got = collect(1.8)
texts = [x.text for _, x in got if x.get_type() == "STATUSTEXT"]
check("offboard_loss_statustext", any("Offboard lost" in t for t in texts), f"{texts}")
check("heartbeat_armed_flag", len(armed_hb) > 0 or any(x.get_type() == "HEARTBEAT" and x.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED for _, x in got))
check("no_bad_data", result["counts"].get("BAD_DATA", 0) == 0, f"{result['counts'].get('BAD_DATA', 0)} bad frames")
print(json.dumps(result))
