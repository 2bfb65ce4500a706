#!/usr/bin/env python3
"""Measure the real ArduCopter SITL's climb-rate response to climb-rate steps, with pymavlink
only (nothing of rendezvous in the loop): GUIDED_NOGPS, SET_ATTITUDE_TARGET at 20 Hz (level,
thrust as a climb-rate demand), steps of the demand mid-air, LOCAL_POSITION_NED at 50 Hz.

    step_response.py ARDUPILOT_DIR OUT.csv [INSTANCE]

Writes CSV rows `t_s,demand_mps,climb_mps,height_m` from the first step on. Used for
docs/autopilots.md and the built-in SITL's ArduCopter climb model (src/sitl/plant.rs).
"""
import os, subprocess, sys, tempfile, time
from pymavlink import mavutil

ardupilot, out_path = sys.argv[1], sys.argv[2]
instance = int(sys.argv[3]) if len(sys.argv) > 3 else 7
port = 14700 + instance
rundir = tempfile.mkdtemp(prefix="ap-step-")
env = dict(os.environ, SITL_RUNDIR=rundir)
proc = subprocess.Popen([os.path.join(ardupilot, "run.sh"), "copter", str(port), str(instance)],
                        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
try:
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)
    m.wait_heartbeat(timeout=30)
    for mid in (32, 30):
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 20000, 0, 0, 0, 0, 0)
    speed_up, speed_dn = 2.5, 1.5  # WPNAV_SPEED_UP/DN defaults [m/s]

    def thrust_of(w):
        return 0.5 + 0.5 * w / (speed_up if w >= 0 else speed_dn)

    def send(w):
        m.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, thrust_of(w))

    rows, state = [], {"vz": None, "z": None}

    def pump(duration, w, record, t0=None):
        end = time.time() + duration
        next_send = 0.0
        while time.time() < end:
            now = time.time()
            if now >= next_send:
                send(w)
                next_send = now + 0.05
            # Drain everything that has arrived, so a sample's time is its arrival's.
            msg = m.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    state["vz"], state["z"] = msg.vz, msg.z
                    if record:
                        rows.append((time.time() - t0, w, -msg.vz, -msg.z))
                msg = m.recv_match(blocking=False)

    # Wait for the EKF (position), then GUIDED_NOGPS and arm, retrying while pre-arm fails.
    deadline = time.time() + 120
    while time.time() < deadline:
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        pump(1.0, -1.0, False)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        if hb is not None and hb.base_mode & 128 and hb.custom_mode == 20:
            break
    pump(8.0, 1.0, False)        # climb to about 5 m
    pump(5.0, 0.0, False)        # settle
    t0 = time.time()
    for w, dur in [(-0.6, 4), (0.0, 4), (1.0, 4), (0.0, 4), (-1.0, 3), (0.0, 4), (0.5, 4), (0.0, 4)]:
        pump(dur, w, True, t0)
    with open(out_path, "w") as f:
        f.write("t_s,demand_mps,climb_mps,height_m\n")
        for r in rows:
            f.write("%.3f,%.3f,%.4f,%.3f\n" % r)
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)
    print(f"{len(rows)} rows written to {out_path}")
finally:
    proc.terminate()
    proc.wait()
