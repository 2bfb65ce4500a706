#!/usr/bin/env python3
"""Counts command reversals in drone decision logs (drone.decisions.jsonl of a flight folder).

A reversal is a sign change between two commands each beyond half its limit: the east or north
acceleration command swinging from beyond +amax/(2*sqrt 2) to beyond -amax/(2*sqrt 2), or the
climb command from beyond +wmax/2 to beyond wmin/2 (the vertical counted below 3 m). Only the
MPC's own phases (active, touchdown) count.

    sitl/reversals.py FLIGHT_DIR... [--amax 5] [--wmax 1] [--wmin -1]

Prints one line per flight: east, north and vertical reversals.
"""
import argparse
import json
import math
import os


def reversals(values, half):
    count, last = 0, 0
    for v in values:
        sign = 1 if v > half else (-1 if v < -half else 0)
        if sign and last and sign != last:
            count += 1
        if sign:
            last = sign
    return count


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("flights", nargs="+")
    ap.add_argument("--amax", type=float, default=5.0)
    ap.add_argument("--wmax", type=float, default=1.0)
    ap.add_argument("--wmin", type=float, default=-1.0)
    a = ap.parse_args()
    half_a = a.amax / math.sqrt(2) / 2
    for flight in a.flights:
        rows = []
        with open(os.path.join(flight, "drone.decisions.jsonl")) as f:
            for line in f:
                r = json.loads(line)
                if r.get("phase") in ("active", "touchdown") and r.get("command"):
                    rows.append(r)
        east = reversals([r["command"][0] for r in rows], half_a)
        north = reversals([r["command"][1] for r in rows], half_a)
        low = [r["command"][2] for r in rows if (r.get("own") or {}).get("h", 99) < 3.0]
        # Climb commands are asymmetric (wmin..wmax): scale each side by its own limit.
        vert = reversals([w / a.wmax if w > 0 else -w / a.wmin for w in low], 0.5)
        print(f"{flight}: east {east}, north {north}, vertical below 3 m {vert}")


if __name__ == "__main__":
    main()
