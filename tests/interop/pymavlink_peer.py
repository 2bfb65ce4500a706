#!/usr/bin/env python3
"""pymavlink as an independent MAVLink peer of rendezvous.

Part 1 plays a minimal ArduCopter to the drone daemon (`rendezvous uav`) and checks its
setpoint stream: identity (component 191, MAV_TYPE_ONBOARD_CONTROLLER), telemetry-rate
requests, the GUIDED_NOGPS mode request, rate, unit quaternions, thrust range, type_mask; then
the failsafes: telemetry stall -> level, slowly climbing hold setpoints, telemetry back -> the
controller's setpoints resume, the pilot
switching to LOITER -> the daemon stops commanding and exits.

Part 2 reads the built-in simulated autopilot (`rendezvous autopilot`) with pymavlink: its
HEARTBEAT, and LOCAL_POSITION_NED at the rate asked for with SET_MESSAGE_INTERVAL.

Part 3 plays an ArduCopter that holds a MAVLink 2 signing key (pymavlink's signing, unsigned
input refused) to `rendezvous uav --mavlink-key`: every frame the daemon sends must carry a
good signature, the unsigned LOCAL_POSITION_NED frames an intruder injects must be refused
and counted by the daemon, and the key must appear in none of its output or log files.

Usage: pymavlink_peer.py PATH_TO_RENDEZVOUS_BINARY. Prints one JSON object; exit 0 on pass.
"""

import hashlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

GUIDED_NOGPS = 20
LOITER = 5
failures = []


# ArduCopter 4.6's values of the parameters the daemon reads before taking control; this
# stand-in autopilot answers PARAM_REQUEST_READ with them, as ArduCopter does.
PARAMS = {
    "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0, "WPNAV_ACCEL_Z": 100.0,
    "PSC_JERK_Z": 5.0, "GUID_OPTIONS": 0.0, "GUID_TIMEOUT": 3.0,
}


def answer_param(conn, m, asked):
    name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
    asked.add(name)
    if name in PARAMS:
        index = sorted(PARAMS).index(name)
        conn.mav.param_value_send(name.encode(), PARAMS[name], mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), index)


def check(cond, what):
    if not cond:
        failures.append(what)


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def part1(binary, result):
    ap_port = free_udp_port()
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{ap_port}", source_system=1, source_component=1, dialect="ardupilotmega"
    )
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    tmp = tempfile.mkdtemp()
    key = os.path.join(tmp, "link.key")
    with open(key, "wb") as f:
        f.write(b"interop test key, 32 bytes long!")
    os.chmod(key, 0o600)
    daemon = subprocess.Popen(
        [
            binary, "uav",
            "--mavlink", f"udpout:127.0.0.1:{ap_port}",
            "--peer", f"127.0.0.1:{sink.getsockname()[1]}",
            "--listen", "127.0.0.1:0",
            "--key-file", key,
            "--autopilot", "ardupilot",
            "--timeout", "30",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    mode = 3  # ALT_HOLD until asked
    start = time.monotonic()
    next_tel = next_hb = start
    setpoints = []  # (t, msg)
    heartbeats = []
    interval_requests = set()
    mode_requests = []
    params_asked = set()
    stall = (6.0, 7.5)
    loiter_at = 10.0
    while time.monotonic() - start < 13.0:
        now = time.monotonic()
        t = now - start
        if now >= next_hb:
            next_hb += 1.0
            custom = LOITER if t >= loiter_at else mode
            conn.mav.heartbeat_send(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED, custom, mav.MAV_STATE_ACTIVE,
            )
        if now >= next_tel:
            next_tel += 0.02
            if not (stall[0] <= t < stall[1]):
                ms = int(t * 1000)
                conn.mav.local_position_ned_send(ms, 0.0, 0.0, -7.0, 0.0, 0.0, 0.0)
                conn.mav.attitude_send(ms, 0.0, 0.0, 1.5707963, 0.0, 0.0, 0.0)
        m = conn.recv_match(blocking=True, timeout=0.005)
        if m is None:
            continue
        typ = m.get_type()
        if typ == "HEARTBEAT":
            heartbeats.append((m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot))
        elif typ == "SET_ATTITUDE_TARGET":
            setpoints.append((t, m))
        elif typ == "PARAM_REQUEST_READ":
            answer_param(conn, m, params_asked)
        elif typ == "COMMAND_LONG":
            if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                interval_requests.add((int(m.param1), round(1e6 / m.param2)))
            elif m.command == mav.MAV_CMD_DO_SET_MODE:
                mode_requests.append((t, int(m.param2)))
                if int(m.param2) == GUIDED_NOGPS and t < loiter_at:
                    mode = GUIDED_NOGPS
            conn.mav.command_ack_send(m.command, mav.MAV_RESULT_ACCEPTED)
    try:
        out, err = daemon.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        daemon.kill()
        out, err = daemon.communicate()
        failures.append("daemon did not exit after the pilot took over")

    check(set(PARAMS) <= params_asked, f"the daemon asked for {sorted(params_asked)}, not all of {sorted(PARAMS)}")
    check(heartbeats, "no heartbeat from the daemon")
    check(all(h[1] == 191 and h[2] == mav.MAV_TYPE_ONBOARD_CONTROLLER for h in heartbeats),
          f"heartbeat identity {set(heartbeats)}")
    check((32, 50) in interval_requests and (30, 50) in interval_requests,
          f"telemetry-rate requests {interval_requests}")
    check(any(r[1] == GUIDED_NOGPS for r in mode_requests), f"mode requests {mode_requests}")
    first_mode_request = min((r[0] for r in mode_requests if r[1] == GUIDED_NOGPS), default=None)
    before_request = [s for s in setpoints if first_mode_request is not None and s[0] < first_mode_request]
    check(len(before_request) >= 10, f"only {len(before_request)} setpoints streamed before the mode request")

    steady = [s for s in setpoints if 1.0 <= s[0] < stall[0]]
    rate = (len(steady) - 1) / (steady[-1][0] - steady[0][0]) if len(steady) > 1 else 0.0
    check(abs(rate - 20.0) <= 1.5, f"setpoint rate {rate:.2f} Hz")
    norms = [abs(sum(q * q for q in s[1].q) ** 0.5 - 1.0) for s in setpoints]
    check(max(norms, default=1.0) < 1e-5, f"quaternion norm error {max(norms, default=None)}")
    check(all(0.0 <= s[1].thrust <= 1.0 for s in setpoints), "thrust out of [0, 1]")
    check(all(s[1].type_mask == 7 for s in setpoints), f"type masks {set(s[1].type_mask for s in setpoints)}")
    check(all(s[1].target_system == 1 and s[1].target_component == 1 for s in setpoints), "setpoint target")
    # Level hover with the vehicle facing east (NED yaw 90 deg): thrust near 0.5, yaw kept.
    check(all(0.3 <= s[1].thrust <= 0.7 for s in steady), "hover thrust far from 0.5")
    during_stall = [s for s in setpoints if stall[0] + 0.6 <= s[0] < stall[1]]
    after_stall = [s for s in setpoints if stall[1] + 0.3 <= s[0] < loiter_at]
    # Stale telemetry: the daemon holds the drone level and climbing slowly (ArduPilot thrust
    # above 0.5 is a climb) instead of leaving it on its last, possibly descending, setpoint.
    def tilt(q):
        w, x, y, z = q
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        return max(abs(roll), abs(pitch))
    check(len(during_stall) >= 10, f"only {len(during_stall)} hold setpoints on stale telemetry")
    check(all(tilt(s[1].q) < 1e-3 for s in during_stall), "hold setpoints on stale telemetry not level")
    check(all(s[1].thrust > 0.5 for s in during_stall), "hold setpoints on stale telemetry do not climb")
    check(len(after_stall) > 20, "setpoints did not resume after telemetry returned")
    after_loiter = [s for s in setpoints if s[0] >= loiter_at + 1.2]
    check(not after_loiter, f"{len(after_loiter)} setpoints after the pilot switched to LOITER")
    report = {}
    try:
        report = json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        failures.append(f"no JSON report from the daemon; stderr: {err.decode()[-500:]}")
    check(report.get("phase") == "released", f"final phase {report.get('phase')}")
    check(daemon.returncode == 3, f"exit code {daemon.returncode} (3 = finished without landing)")
    result["part1"] = {
        "setpoints": len(setpoints),
        "rate_hz": round(rate, 3),
        "mode_requests": mode_requests[:3],
        "during_stall": len(during_stall),
        "after_stall": len(after_stall),
        "after_loiter": len(after_loiter),
        "phase": report.get("phase"),
        "stale_telemetry_steps": report.get("stale_telemetry_steps"),
    }


def part2(binary, result):
    port = free_udp_port()
    ap = subprocess.Popen(
        [binary, "autopilot", "--listen", f"127.0.0.1:{port}", "--timeout", "8"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(0.5)
        gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        check(hb is not None and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA, f"SITL heartbeat {hb}")
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        check(ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, f"interval ack {ack}")
        times, zs = [], []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            m = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
            if m is not None:
                times.append(time.monotonic())
                zs.append(m.z)
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        check(abs(rate - 20.0) <= 2.0, f"SITL LOCAL_POSITION_NED rate {rate:.2f} Hz")
        check(zs and all(abs(z + 7.0) < 0.1 for z in zs), "SITL not holding 7 m")
        result["part2"] = {"rate_hz": round(rate, 3), "samples": len(times), "z_first": zs[0] if zs else None}
    finally:
        ap.kill()
        ap.wait()


def part3(binary, result):
    ap_port = free_udp_port()
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{ap_port}", source_system=1, source_component=1, dialect="ardupilotmega"
    )
    conn.mav.robust_parsing = True
    secret = hashlib.sha256(b"interop signing passphrase").digest()
    conn.setup_signing(secret, sign_outgoing=True, allow_unsigned_callback=None, link_id=1)
    # An intruder on the same radio: same system and component, no key.
    intruder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    tmp = tempfile.mkdtemp()
    link_key = os.path.join(tmp, "link.key")
    with open(link_key, "wb") as f:
        f.write(b"interop test key, 32 bytes long!")
    os.chmod(link_key, 0o600)
    mavlink_key = os.path.join(tmp, "mavlink.key")
    with open(mavlink_key, "w") as f:
        f.write(secret.hex() + "\n")
    os.chmod(mavlink_key, 0o600)
    logs = os.path.join(tmp, "logs")
    daemon = subprocess.Popen(
        [
            binary, "uav",
            "--mavlink", f"udpout:127.0.0.1:{ap_port}",
            "--peer", f"127.0.0.1:{sink.getsockname()[1]}",
            "--listen", "127.0.0.1:0",
            "--key-file", link_key,
            "--mavlink-key", mavlink_key,
            "--autopilot", "ardupilot",
            "--timeout", "30",
            "--log-dir", logs,
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    mode = 3
    start = time.monotonic()
    next_tel = next_hb = start
    setpoints = 0
    injected = 0
    loiter_at = 5.0
    while time.monotonic() - start < 6.5:
        now = time.monotonic()
        t = now - start
        if now >= next_hb:
            next_hb += 1.0
            custom = LOITER if t >= loiter_at else mode
            conn.mav.heartbeat_send(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED, custom, mav.MAV_STATE_ACTIVE,
            )
        if now >= next_tel:
            next_tel += 0.02
            ms = int(t * 1000)
            conn.mav.local_position_ned_send(ms, 0.0, 0.0, -7.0, 0.0, 0.0, 0.0)
            conn.mav.attitude_send(ms, 0.0, 0.0, 1.5707963, 0.0, 0.0, 0.0)
            if 2.0 <= t < 4.0:
                spoof = intruder.local_position_ned_encode(ms, 0.0, 0.0, -30.0, 0.0, 0.0, 0.0)
                conn.write(spoof.pack(intruder))
                injected += 1
        m = conn.recv_match(blocking=True, timeout=0.005)
        if m is None:
            continue
        typ = m.get_type()
        if typ == "SET_ATTITUDE_TARGET":
            setpoints += 1
        elif typ == "PARAM_REQUEST_READ":
            answer_param(conn, m, set())
        elif typ == "COMMAND_LONG":
            if m.command == mav.MAV_CMD_DO_SET_MODE and int(m.param2) == GUIDED_NOGPS and t < loiter_at:
                mode = GUIDED_NOGPS
            conn.mav.command_ack_send(m.command, mav.MAV_RESULT_ACCEPTED)
    try:
        out, err = daemon.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        daemon.kill()
        out, err = daemon.communicate()
        failures.append("signed daemon did not exit after the pilot took over")
    sig = conn.mav.signing
    check(sig.goodsig_count > 50, f"only {sig.goodsig_count} good signatures from the daemon")
    check(sig.badsig_count == 0, f"{sig.badsig_count} bad signatures from the daemon")
    check(sig.reject_count == 0, f"{sig.reject_count} unsigned frames from the daemon")
    check(setpoints > 50, f"only {setpoints} signed setpoints")
    report = {}
    try:
        report = json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        failures.append(f"no JSON report from the signed daemon; stderr: {err.decode()[-500:]}")
    signing = report.get("mavlink_signing") or {}
    check(signing.get("rejected_unsigned") == injected,
          f"daemon refused {signing.get('rejected_unsigned')} unsigned frames, {injected} injected")
    check(signing.get("rejected_bad_signature") == 0, f"daemon signing counts {signing}")
    check((signing.get("accepted_signed") or 0) > 100, f"daemon signing counts {signing}")
    # The key, raw or as hex, in nothing the daemon wrote.
    hexkey = secret.hex().encode()
    leaks = ["stdout"] if secret in out or hexkey in out else []
    leaks += ["stderr"] if secret in err or hexkey in err else []
    files = 0
    for root, _, names in os.walk(logs):
        for name in names:
            files += 1
            with open(os.path.join(root, name), "rb") as f:
                data = f.read()
            if secret in data or hexkey in data:
                leaks.append(name)
    check(files >= 2, f"only {files} log files written")
    check(not leaks, f"the signing key appears in {leaks}")
    result["part3"] = {
        "setpoints": setpoints,
        "good_signatures": sig.goodsig_count,
        "injected_unsigned": injected,
        "daemon_signing": signing,
        "log_files_checked": files,
    }


def main():
    binary = sys.argv[1]
    result = {}
    part1(binary, result)
    part2(binary, result)
    part3(binary, result)
    result["failures"] = failures
    print(json.dumps(result))
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
