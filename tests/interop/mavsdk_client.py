#!/usr/bin/env python3
"""MAVSDK (the native library, `mavsdk` 4.x on PyPI) as a ground station flying the built-in
simulated autopilot, as a new user would:

    mavsdk_client.py RENDEZVOUS_BINARY ardupilot|px4

Starts `rendezvous autopilot --on-ground --out udp:127.0.0.1:PORT` with MAVSDK listening on
PORT (the usual `udpin` set-up: the autopilot must find the ground station, not the other way
round), then: discovery; telemetry (position, home, attitude, battery, flight mode, armed,
landed state, health); parameters read and set; arm; take-off; attitude control (PX4: MAVSDK's
Offboard attitude; ArduPilot: SET_ATTITUDE_TARGET through MAVSDK's MAVLink passthrough in
GUIDED_NOGPS); land; disarm. Every step checks values, not only that the call returned.

Prints one JSON line at the end: {"failures": [...], "figures": {...}, "autopilot": {...the
SITL's own --json report: the commands it received, by name...}}.
"""

import asyncio
import json
import math
import socket
import subprocess
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.offboard import Attitude
from mavsdk.plugins.telemetry import FlightMode, LandedState

# The built-in scenario's frame origin (runtime::sitl::SITL_ORIGIN: KTH, Stockholm).
ORIGIN_LAT, ORIGIN_LON = 59.3497, 18.0788

failures = []
figures = {}


def check(ok, what):
    if not ok:
        failures.append(what)
    return ok


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


async def first(gen, timeout=10.0, cond=lambda v: True):
    """The first value of a MAVSDK subscription that satisfies `cond`, or None."""
    async def go():
        async for v in gen:
            if cond(v):
                return v
    try:
        return await asyncio.wait_for(go(), timeout)
    except asyncio.TimeoutError:
        return None


async def fly(profile, port):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        t0 = time.time()
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        if not check(system is not None, "MAVSDK found no autopilot in 10 s"):
            return
        figures["discovered_after_s"] = round(time.time() - t0, 2)
        telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        # Home comes when MAVSDK asks for it (and, from PX4, every few seconds): listen at once.
        homes = []

        async def collect_homes():
            async for h in telemetry.subscribe_home():
                homes.append(h)
        home_task = asyncio.ensure_future(collect_homes())

        health = await first(telemetry.subscribe_health(), 10,
                             lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable)
        check(health is not None, "health never had global position, home and armable")
        pos = await first(telemetry.subscribe_position(), 5)
        if check(pos is not None, "no position"):
            figures["position"] = [pos.latitude_deg, pos.longitude_deg, pos.relative_altitude_m]
            # The thesis drone starts about 40 m from the origin.
            check(abs(pos.latitude_deg - ORIGIN_LAT) < 0.002 and abs(pos.longitude_deg - ORIGIN_LON) < 0.002,
                  f"position {pos.latitude_deg}, {pos.longitude_deg} is not near the scenario's origin")
            check(abs(pos.relative_altitude_m) < 0.5, f"on the ground, relative altitude {pos.relative_altitude_m}")
        # The last home MAVSDK has (it asked for it on discovery, before we subscribed).
        home = homes[-1] if homes else await telemetry.home()
        if check(home is not None and not math.isnan(home.latitude_deg), "no home"):
            check(abs(home.latitude_deg - pos.latitude_deg) < 1e-5 and abs(home.longitude_deg - pos.longitude_deg) < 1e-5,
                  f"home {home.latitude_deg}, {home.longitude_deg} is not where it stands")
        att = await first(telemetry.subscribe_attitude_euler(), 5)
        check(att is not None and abs(att.roll_deg) < 1 and abs(att.pitch_deg) < 1, f"attitude on the ground {att}")
        battery = await first(telemetry.subscribe_battery(), 5)
        if check(battery is not None, "no battery"):
            figures["battery"] = [battery.voltage_v, battery.remaining_percent]
            check(13.0 < battery.voltage_v < 17.0 and 90 <= battery.remaining_percent <= 100,
                  f"battery {battery.voltage_v} V {battery.remaining_percent} %")
        mode = await first(telemetry.subscribe_flight_mode(), 5)
        check(mode in (FlightMode.HOLD,), f"flight mode at the start {mode}")
        armed = await first(telemetry.subscribe_armed(), 5)
        check(armed is False, f"armed at the start: {armed}")
        landed = await first(telemetry.subscribe_landed_state(), 5)
        check(landed == LandedState.ON_GROUND, f"landed state at the start {landed}")

        # Parameters: read one the profile's behaviour depends on, set it, read it back.
        name, default, new = ("WPNAV_SPEED_UP", 250.0, 300.0) if profile == "ardupilot" else ("MPC_THR_HOVER", 0.5, 0.52)
        value = await param.get_param_float(name)
        check(abs(value - default) < 1e-4, f"{name} read {value}, default {default}")
        await param.set_param_float(name, new)
        value = await param.get_param_float(name)
        check(abs(value - new) < 1e-4, f"{name} read {value} after setting {new}")
        await param.set_param_float(name, default)
        all_params = await param.get_all_params()
        figures["params"] = len(all_params.float_params) + len(all_params.int_params)
        check(figures["params"] >= 5, f"only {figures['params']} parameters listed")

        await action.set_takeoff_altitude(5.0)
        await action.arm()
        check(await first(telemetry.subscribe_armed(), 5, lambda a: a) is not None, "not armed after arm()")
        await action.takeoff()
        up = await first(telemetry.subscribe_position(), 20, lambda p: p.relative_altitude_m > 4.5)
        check(up is not None, "take-off did not reach 4.5 m in 20 s")
        await asyncio.sleep(3)
        pos = await telemetry.position()
        figures["after_takeoff_m"] = round(pos.relative_altitude_m, 2)
        check(4.0 < pos.relative_altitude_m < 6.0, f"after take-off to 5 m: {pos.relative_altitude_m} m")
        landed = await first(telemetry.subscribe_landed_state(), 3)
        check(landed == LandedState.IN_AIR, f"landed state after take-off {landed}")

        # Attitude control from outside: roll 10° for 3 s.
        if profile == "px4":
            offboard = OffboardAsync(system)
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            await offboard.start()
            await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5))
            mode = await first(telemetry.subscribe_flight_mode(), 3, lambda m: m == FlightMode.OFFBOARD)
            check(mode == FlightMode.OFFBOARD, "not in OFFBOARD after offboard.start()")
            await asyncio.sleep(3)
            att = await telemetry.attitude_euler()
            figures["attitude_roll_deg"] = round(att.roll_deg, 2)
            check(abs(att.roll_deg - 10.0) < 1.0, f"offboard roll 10°: {att.roll_deg}")
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            await asyncio.sleep(1)
            await offboard.stop()
        else:
            direct = MavlinkDirectAsync(system)
            sysid = await system.get_system_id()

            def attitude_target(roll_deg):
                r = math.radians(roll_deg) / 2
                q = [math.cos(r), math.sin(r), 0.0, 0.0]
                return MavlinkMessage(
                    message_name="SET_ATTITUDE_TARGET", system_id=245, component_id=190,
                    target_system_id=sysid, target_component_id=1,
                    fields_json=json.dumps({"time_boot_ms": 0, "target_system": sysid, "target_component": 1,
                                            "type_mask": 7, "q": q, "body_roll_rate": 0, "body_pitch_rate": 0,
                                            "body_yaw_rate": 0, "thrust": 0.5, "thrust_body": [0, 0, 0]}))

            async def stream(roll_deg, seconds):
                end = time.time() + seconds
                while time.time() < end:
                    await direct.send_message(attitude_target(roll_deg))
                    await asyncio.sleep(0.05)

            await stream(0.0, 0.5)
            await direct.send_message(MavlinkMessage(
                message_name="COMMAND_LONG", system_id=245, component_id=190, target_system_id=sysid,
                target_component_id=1, fields_json=json.dumps({
                    "target_system": sysid, "target_component": 1, "command": 176, "confirmation": 0,
                    "param1": 1, "param2": 20, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0})))
            await stream(10.0, 3.0)
            mode = await telemetry.flight_mode()
            figures["mode_during_attitude"] = str(mode)
            att = await telemetry.attitude_euler()
            figures["attitude_roll_deg"] = round(att.roll_deg, 2)
            check(abs(att.roll_deg - 10.0) < 1.0, f"GUIDED_NOGPS roll 10°: {att.roll_deg}")
            await stream(0.0, 1.0)

        await action.land()
        down = await first(telemetry.subscribe_landed_state(), 30, lambda s: s == LandedState.ON_GROUND)
        check(down is not None, "not on the ground 30 s after land()")
        disarmed = await first(telemetry.subscribe_armed(), 10, lambda a: not a)
        check(disarmed is not None, "not disarmed after landing")
        # Arm and disarm on the ground: the disarm() call itself (out of LAND first: neither
        # autopilot arms in it).
        await action.hold()
        await action.arm()
        check(await first(telemetry.subscribe_armed(), 5, lambda a: a) is not None, "arm() on the ground")
        await action.disarm()
        check(await first(telemetry.subscribe_armed(), 5, lambda a: not a) is not None, "disarm() did not disarm")
        # A second flight: take off, go somewhere, return to launch (it lands there itself).
        if profile == "px4":
            await param.set_param_float("RTL_RETURN_ALT", 8.0)
        else:
            await param.set_param_int("RTL_ALT", 800)
        # Arming sets home where it stands (both autopilots do).
        home = await telemetry.position()
        await action.arm()
        await asyncio.sleep(1)
        new_home = await telemetry.home()
        check(abs(new_home.latitude_deg - home.latitude_deg) * 111_320.0 < 0.5
              and abs(new_home.longitude_deg - home.longitude_deg) * 56_700.0 < 0.5,
              f"home after arming {new_home.latitude_deg}, {new_home.longitude_deg}, not where it stood")
        await action.takeoff()
        await first(telemetry.subscribe_position(), 20, lambda p: p.relative_altitude_m > 4.5)
        north = home.latitude_deg + 10.0 / 111_320.0
        await action.goto_location(north, home.longitude_deg, home.absolute_altitude_m + 6.0, 0.0)
        there = await first(telemetry.subscribe_position(), 25,
                            lambda p: abs(p.latitude_deg - north) * 111_320.0 < 1.0)
        check(there is not None, "goto_location 10 m north did not get there in 25 s")
        await action.return_to_launch()
        back = await first(telemetry.subscribe_landed_state(), 60, lambda s: s == LandedState.ON_GROUND)
        check(back is not None, "return_to_launch did not land in 60 s")
        pos = await telemetry.position()
        off_m = math.hypot((pos.latitude_deg - home.latitude_deg) * 111_320.0,
                           (pos.longitude_deg - home.longitude_deg) * 111_320.0 * math.cos(math.radians(home.latitude_deg)))
        figures["rtl_landed_off_home_m"] = round(off_m, 2)
        check(off_m < 1.5, f"return_to_launch landed {off_m:.1f} m from home")
        check(await first(telemetry.subscribe_armed(), 10, lambda a: not a) is not None, "not disarmed after RTL")
        figures["flight_s"] = round(time.time() - t0, 1)
        figures["homes"] = len(homes)
        home_task.cancel()
        # Let MAVSDK run on for a while: anything it asks for again and again shows now.
        await asyncio.sleep(5)


def main():
    binary, profile = sys.argv[1], sys.argv[2]
    port = free_port()
    sitl = subprocess.Popen(
        [binary, "autopilot", "--listen", "127.0.0.1:0", "--out", f"udp:127.0.0.1:{port}",
         "--on-ground", "--autopilot", profile, "--timeout", "240", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    report = {}
    try:
        asyncio.run(asyncio.wait_for(fly(profile, port), 220))
    except Exception as e:  # a MAVSDK call that failed: say which
        failures.append(f"{type(e).__name__}: {e}")
    finally:
        sitl.terminate()
        try:
            out, _ = sitl.communicate(timeout=10)
            report = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        except Exception as e:
            failures.append(f"no report from the SITL: {e}")
    print(json.dumps({"failures": failures, "figures": figures,
                      "autopilot": {"commands": report.get("commands"), "setpoints": report.get("setpoints")}}))


if __name__ == "__main__":
    main()
