#!/usr/bin/env python3
"""Asks an autopilot the questions a ground station asks and records its answers.

    command_probe.py URL ardupilot|px4 [--fly]

URL is a pymavlink connection string (udpin:127.0.0.1:PORT for a SITL that sends to PORT,
udpout:HOST:PORT for one that listens). Prints one JSON object: for every probe, the
COMMAND_ACK's result (or null when none came within 3 s), whom the ACK was addressed to, and
what else the autopilot sent in answer. With --fly it also arms, takes off to 5 m, tries a
disarm in flight, lands and waits for the disarm.

The same probe runs against the real ArduCopter and PX4 SITLs (their answers are recorded in
tests/data/command_results.json) and against `rendezvous autopilot` (tests/interop.rs), so
the built-in SITL is held to what the real autopilots answer, not to our reading of them.
"""

import json
import math
import sys
import time

from pymavlink import mavutil

GCS_SYSTEM, GCS_COMPONENT = 245, 190


def main():
    url, profile = sys.argv[1], sys.argv[2]
    fly = "--fly" in sys.argv
    m = mavutil.mavlink_connection(url, source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
    mav = mavutil.mavlink
    out = {"profile": profile, "probes": {}}

    def heartbeat():
        m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    deadline = time.time() + 120
    hb = None
    while time.time() < deadline:
        heartbeat()
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if hb is not None and hb.get_srcComponent() == 1:
            break
    if hb is None:
        print(json.dumps({"error": "no heartbeat"}))
        sys.exit(1)
    sysid = hb.get_srcSystem()
    out["system"] = sysid
    last_hb = {"msg": hb}

    def pump(seconds, want=None, cond=None):
        """Reads for `seconds`; the messages of type `want` (a set of names) seen."""
        seen = []
        end = time.time() + seconds
        next_hb = time.time()
        while time.time() < end:
            if time.time() >= next_hb:
                heartbeat()
                next_hb = time.time() + 1
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                last_hb["msg"] = msg
            if want is None or msg.get_type() in want:
                seen.append(msg)
            if cond is not None and cond(msg):
                break
        return seen

    def command(name, cmd, params, use_int=False, target=None, also=(), wait=3.0):
        target = sysid if target is None else target
        p = list(params) + [0] * (7 - len(params))
        if use_int:
            m.mav.command_int_send(target, 1, mav.MAV_FRAME_GLOBAL, cmd, 0, 0,
                                   p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6])
        else:
            m.mav.command_long_send(target, 1, cmd, 0, *p)
        want = {"COMMAND_ACK", *also}
        seen = pump(wait, want, cond=lambda msg: msg.get_type() == "COMMAND_ACK" and msg.command == cmd)
        if also:
            # What a command asks for may follow its ACK.
            seen += pump(1.0, set(also))
        acks = [s for s in seen if s.get_type() == "COMMAND_ACK" and s.command == cmd]
        rec = {"result": None, "others": sorted({s.get_type() for s in seen if s.get_type() != "COMMAND_ACK"})}
        if acks:
            a = acks[0]
            rec["result"] = mav.enums["MAV_RESULT"][a.result].name
            rec["ack_target"] = [a.target_system, a.target_component]
        out["probes"][name] = rec
        return rec

    def rate(name, seconds=2.0):
        return len(pump(seconds, {name})) / seconds

    MSG = {"AUTOPILOT_VERSION": 148, "HOME_POSITION": 242, "GLOBAL_POSITION_INT": 33,
           "ATTITUDE": 30, "GPS_GLOBAL_ORIGIN": 49}
    R = mav.MAV_CMD_REQUEST_MESSAGE
    command("request_autopilot_version_broadcast", R, [MSG["AUTOPILOT_VERSION"]], target=0,
            also={"AUTOPILOT_VERSION"})
    command("request_home_position_int", R, [MSG["HOME_POSITION"]], use_int=True, also={"HOME_POSITION"})
    command("request_unknown_message", R, [60000])
    command("get_message_interval", mav.MAV_CMD_GET_MESSAGE_INTERVAL, [MSG["ATTITUDE"]],
            also={"MESSAGE_INTERVAL"})
    command("set_interval_global_position_5hz", mav.MAV_CMD_SET_MESSAGE_INTERVAL,
            [MSG["GLOBAL_POSITION_INT"], 200000])
    out["probes"]["set_interval_global_position_5hz"]["rate_hz"] = rate("GLOBAL_POSITION_INT")
    command("set_interval_global_position_off", mav.MAV_CMD_SET_MESSAGE_INTERVAL,
            [MSG["GLOBAL_POSITION_INT"], -1])
    pump(0.5)
    out["probes"]["set_interval_global_position_off"]["rate_hz"] = rate("GLOBAL_POSITION_INT")
    command("set_interval_unknown_message", mav.MAV_CMD_SET_MESSAGE_INTERVAL, [60000, 100000])
    made_up = [1, 99] if profile == "ardupilot" else [1, 13, 0]
    command("set_mode_made_up", mav.MAV_CMD_DO_SET_MODE, made_up)
    command("unknown_command", 31999, [])
    command("takeoff_disarmed", mav.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, 5])
    rec = command("request_autopilot_version", R, [MSG["AUTOPILOT_VERSION"]], also={"AUTOPILOT_VERSION"})
    versions = [v for v in pump(1.5, {"AUTOPILOT_VERSION"})] if not rec["others"] else []
    command("request_autopilot_version_broadcast_late", R, [MSG["AUTOPILOT_VERSION"]], target=0,
            also={"AUTOPILOT_VERSION"})
    mission = [1, 3] if profile == "ardupilot" else [1, 4, 4]
    command("set_mode_auto_without_mission", mav.MAV_CMD_DO_SET_MODE, mission)
    m.mav.param_set_send(sysid, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    out["probes"]["param_set_unknown"] = {
        "answered": bool(pump(2, {"PARAM_VALUE"}, cond=lambda msg: msg.get_type() == "PARAM_VALUE"))}
    m.mav.param_request_read_send(sysid, 1, b"NO_SUCH_PARAM", -1)
    out["probes"]["param_read_unknown"] = {
        "answered": bool(pump(2, {"PARAM_VALUE"}, cond=lambda msg: msg.get_type() == "PARAM_VALUE"))}

    if fly:
        command("set_interval_global_position_again", mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                [MSG["GLOBAL_POSITION_INT"], 200000])
        guided = [1, 4] if profile == "ardupilot" else None
        if guided:
            command("set_mode_guided", mav.MAV_CMD_DO_SET_MODE, guided)
        # Pre-arm checks take a while on the real ArduCopter (EKF waiting for GPS).
        end = time.time() + 90
        while time.time() < end:
            rec = command("arm", mav.MAV_CMD_COMPONENT_ARM_DISARM, [1])
            if rec["result"] == "MAV_RESULT_ACCEPTED":
                break
            pump(2)
        if profile == "ardupilot":
            rec = command("takeoff", mav.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, 5])
        else:
            # PX4: MIS_TAKEOFF_ALT when param7 is NaN (as MAVSDK sends it).
            rec = command("takeoff", mav.MAV_CMD_NAV_TAKEOFF,
                          [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
        pos = pump(20, {"GLOBAL_POSITION_INT"}, cond=lambda msg: msg.get_type() == "GLOBAL_POSITION_INT"
                   and msg.relative_alt > 2000)
        out["probes"]["takeoff"]["reached_m"] = pos[-1].relative_alt / 1e3 if pos else None
        pump(3)
        command("disarm_in_flight", mav.MAV_CMD_COMPONENT_ARM_DISARM, [0])
        pump(1)
        out["probes"]["disarm_in_flight"]["still_armed"] = bool(
            last_hb["msg"].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        command("land", mav.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
        t0 = time.time()
        pump(40, cond=lambda msg: msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1
             and not msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        out["probes"]["land"]["disarmed_after_s"] = round(time.time() - t0, 1)
        out["probes"]["land"]["armed_at_end"] = bool(last_hb["msg"].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
