//! Landings against the real ArduPilot SITL (ArduCopter 4.6, and ArduRover as the boat),
//! flown by `rendezvous sitl --ardupilot DIR` as a user would run it, whenever
//! `RENDEZVOUS_ARDUPILOT` names a folder like `../shared/ardupilot/` (`.ci/run` sets it when
//! that folder exists). Without it the test prints one line saying so and why;
//! `RENDEZVOUS_ARDUPILOT_CASES=word` flies only the cases whose name contains it.
//!
//! ArduPilot needs about 40 s before it can arm, so the flights run in parallel, a few at a
//! time, and the whole set takes a few minutes of wall time. What each case asserts:
//! `tests/it/real_sitl.rs`.

use crate::real_sitl;

use real_sitl::{Autopilot, Case, Expect};

/// Five flights at once: each real vehicle takes ~10 % of a core, each daemon a little more.
const ARDUPILOT: Autopilot = Autopilot {
    flag: "--ardupilot",
    env: "RENDEZVOUS_ARDUPILOT",
    binary: "bin/arducopter",
    parallel: 5,
    stagger_ms: 300,
    retries: 0,
};

/// ArduCopter ends a landing the daemon handed over in LAND, disarmed.
const LANDED: Expect = Expect::LandedSafely {
    final_modes: &["LAND"],
};

const CASES: &[Case] = &[
    Case {
        name: "centralised",
        args: &["--algorithm", "centralised"],
        expect: LANDED,
    },
    Case {
        name: "distributed",
        args: &["--algorithm", "distributed"],
        expect: LANDED,
    },
    Case {
        name: "cascading",
        args: &["--algorithm", "cascading"],
        expect: LANDED,
    },
    Case {
        name: "centralised, ArduRover boat",
        args: &[
            "--algorithm",
            "centralised",
            "--boat",
            "ardurover",
            "--config",
            "config/ardurover.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "distributed, ArduRover boat",
        args: &[
            "--algorithm",
            "distributed",
            "--boat",
            "ardurover",
            "--config",
            "config/ardurover.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "distributed, boat 1 m/s, 3 m/s wind",
        args: &[
            "--algorithm",
            "distributed",
            "--scenario",
            "sitl/moving-boat-wind.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "centralised, link 0.2 s + 10 % loss",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/link-delay-loss.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "pilot switches to LOITER mid-descent",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/pilot-loiter.toml",
        ],
        expect: Expect::Released { mode: "LOITER" },
    },
    // The companion computer on the flight controller's UART: ArduCopter's SERIAL2 at
    // 921 600 baud through pseudo-terminals and a relay pacing the line
    // (`--mavlink serial:PTY:921600`).
    Case {
        name: "centralised over a 921 600 baud serial line",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/serial.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "over the serial line, the pilot switches to LOITER mid-descent",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/serial-pilot-loiter.toml",
        ],
        expect: Expect::Released { mode: "LOITER" },
    },
    // The daemon killed (SIGKILL) descending through 3 m, with GUID_TIMEOUT 0.3 s as
    // docs/deploy.md says: ArduCopter flies the last command 0.3 s, levels and holds.
    Case {
        name: "killed at 3 m, not restarted: the copter holds",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/kill-3m.toml",
        ],
        expect: Expect::HeldAfterKill {
            mode: "GUIDED_NOGPS",
            min_height_m: 1.0,
            kills: 1,
        },
    },
    Case {
        name: "killed twice in one landing: the third daemon hands over to BRAKE",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/kill-twice.toml",
        ],
        expect: Expect::HeldAfterKill {
            mode: "BRAKE",
            min_height_m: 1.0,
            kills: 2,
        },
    },
    // The real-firmware fault campaign's subset (`bench faults --ardupilot`, all of it in
    // docs/reliability.md): ArduPilot's own failsafes and a GPS glitch, injected mid-descent.
    Case {
        name: "fault row: GPS glitch of 2 m at 3 m",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/faults/gps-glitch-2m-at-3m.toml",
        ],
        expect: Expect::FaultRow,
    },
    Case {
        name: "fault row: battery failsafe (LAND) at 3 m",
        args: &[
            "--algorithm",
            "distributed",
            "--scenario",
            "sitl/ardupilot/faults/battery-low-land-at-3m.toml",
        ],
        expect: Expect::FaultRow,
    },
    Case {
        name: "fault row: RC lost at 3 m, FS_OPTIONS default",
        args: &[
            "--algorithm",
            "cascading",
            "--scenario",
            "sitl/ardupilot/faults/rc-loss-at-3m.toml",
        ],
        expect: Expect::FaultRow,
    },
    Case {
        name: "killed at 3 m, restarted 0.5 s later: lands",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/ardupilot/kill-3m-restart.toml",
        ],
        expect: LANDED,
    },
];

#[test]
fn real_ardupilot_landings() {
    real_sitl::fly_all(&ARDUPILOT, CASES);
}

/// ArduPilot's ship reports to a fixed TCP port (127.0.0.1:5762, whatever the instance), so
/// the ship cases fly **one at a time** (`parallel: 1`), beside the other cases (which use
/// instances from 1 and never that port).
const ARDUPILOT_SHIP: Autopilot = Autopilot {
    parallel: 1,
    ..ARDUPILOT
};

/// The default algorithm lands on SIM_SHIP under way at 1 and 3 m/s (`--boat ship`,
/// `sitl/ardupilot/ship-*.toml`): contact within −0.3 m/s, no violation, and ArduPilot
/// carries the disarmed copter with the ship for 10 s and more within dl.
const SHIP_CASES: &[Case] = &[
    Case {
        name: "ship at 1 m/s",
        args: &[
            "--boat",
            "ship",
            "--config",
            "config/vessel.toml",
            "--scenario",
            "sitl/ardupilot/ship-1ms.toml",
        ],
        expect: Expect::CarriedByShip {
            final_modes: &["LAND"],
            carried_s: 10.0,
        },
    },
    Case {
        name: "ship at 3 m/s",
        args: &[
            "--boat",
            "ship",
            "--config",
            "config/vessel.toml",
            "--scenario",
            "sitl/ardupilot/ship-3ms.toml",
        ],
        expect: Expect::CarriedByShip {
            final_modes: &["LAND"],
            carried_s: 10.0,
        },
    },
];

#[test]
fn real_ardupilot_ship_landings() {
    real_sitl::fly_all(&ARDUPILOT_SHIP, SHIP_CASES);
}
