#!/usr/bin/env python3
"""Flies the cross-built aarch64 binary under qemu-user beside the native one.

`rendezvous simulate` and `rendezvous sitl --clock sim` with each algorithm, on both binaries:
both must land, with the same landing time to the millisecond. Every other figure that differs
is printed with its size (libm's sin/cos/exp are not bit-identical across targets, so the last
digits of a speed may move). Exit status 1 when a landing or a landing time differs.

usage: cross_check.py NATIVE_BIN CROSS_BIN QEMU SYSROOT
"""
import json
import subprocess
import sys

native, cross, qemu, sysroot = sys.argv[1:5]
RUNS = [
    [cmd, "--algorithm", algorithm] + extra
    for cmd, extra in (("simulate", ["--json"]), ("sitl", ["--clock", "sim", "--no-log", "--json"]))
    for algorithm in ("centralised", "distributed", "cascading")
]


def fly(prefix, args):
    out = subprocess.run(prefix + args, capture_output=True, text=True, timeout=900)
    return json.loads(out.stdout)


def numbers(value, path=""):
    if isinstance(value, dict):
        for k, v in value.items():
            yield from numbers(v, f"{path}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from numbers(v, f"{path}[{i}]")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path, float(value)


WALL = ("_ms", "latency", "solve", "wall", "unix_s", "elapsed")
failed = False
for args in RUNS:
    a = fly([native], args)
    b = fly([qemu, "-L", sysroot, cross], args)
    name = " ".join(args[:3])
    ta, tb = a.get("landing_time_s"), b.get("landing_time_s")
    same = a.get("landed") and b.get("landed") and ta is not None and tb is not None and round(ta, 3) == round(tb, 3)
    failed |= not same
    print(f"{'ok ' if same else 'BAD'} {name}: landed {a.get('landed')}/{b.get('landed')}, landing time {ta} s / {tb} s")
    nb = dict(numbers(b))
    for path, x in numbers(a):
        if any(w in path for w in WALL) or path not in nb or nb[path] == x:
            continue
        diff = abs(nb[path] - x)
        print(f"      {path}: {x!r} vs {nb[path]!r} (differ by {diff:.3g})")
sys.exit(1 if failed else 0)
