#!/usr/bin/env python3
"""pymavlink and rendezvous's .tlog files, both ways.

  pymavlink_tlog.py count TLOG   reads TLOG with pymavlink's own reader and prints one JSON
                                 object: the count of every message type, the first/last
                                 timestamps, and the type_masks, frames and sources of
                                 SET_POSITION_TARGET_LOCAL_NED (the boat's velocity targets).
  pymavlink_tlog.py write TLOG   writes a .tlog the way MAVProxy does (8-byte big-endian
                                 microsecond timestamp + the frame pymavlink packs): a 20 Hz
                                 SET_ATTITUDE_TARGET stream of 100 setpoints from component
                                 191, with one 300 ms gap, plus 1 Hz autopilot heartbeats.
"""

import json
import struct
import sys

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav


def count(path):
    log = mavutil.mavlink_connection(path)
    counts = {}
    masks, frames, sources = set(), set(), set()
    first = last = None
    while True:
        m = log.recv_match()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            counts["BAD_DATA"] = counts.get("BAD_DATA", 0) + 1
            continue
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            masks.add(m.type_mask)
            frames.add(m.coordinate_frame)
            sources.add((m.get_srcSystem(), m.get_srcComponent()))
        first = m._timestamp if first is None else first
        last = m._timestamp
    print(json.dumps({
        "counts": counts, "first": first, "last": last,
        "position_target_masks": sorted(masks),
        "position_target_frames": sorted(frames),
        "position_target_sources": sorted(sources),
    }))


class Sink:
    def __init__(self):
        self.buf = b""

    def write(self, b):
        self.buf += b


def write(path):
    t_us = 1_700_000_000_000_000
    companion = mav.MAVLink(Sink(), srcSystem=1, srcComponent=191)
    autopilot = mav.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    with open(path, "wb") as f:
        def record(link, msg):
            f.write(struct.pack(">Q", t_us) + msg.pack(link))

        for i in range(100):
            if i % 20 == 0:
                record(autopilot, autopilot.heartbeat_encode(
                    mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    20, mav.MAV_STATE_ACTIVE))
            record(companion, companion.set_attitude_target_encode(
                i * 50, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5))
            t_us += 300_000 if i == 49 else 50_000
    print(json.dumps({"written": path, "setpoints": 100}))


if __name__ == "__main__":
    {"count": count, "write": write}[sys.argv[1]](sys.argv[2])
