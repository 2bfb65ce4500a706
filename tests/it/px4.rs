//! Landings against the real PX4 SITL with its SIH quadrotor (PX4's own simulator, no
//! Gazebo), flown by `rendezvous sitl --px4 DIR` as a user would run it, whenever
//! `RENDEZVOUS_PX4` names a folder like `../shared/px4/` (`.ci/run` sets it when that folder
//! exists). Without it the test prints one line saying so and why;
//! `RENDEZVOUS_PX4_CASES=word` flies only the cases whose name contains it.
//!
//! Every case starts on the ground: the drone daemon takes off itself (`--allow-arm`:
//! OFFBOARD, arm, level climb), so each is also the take-off case. The boat is the boat
//! daemon's simulated hull (SIH simulates one vehicle, and no wind). What each case
//! asserts: `tests/it/real_sitl.rs`.

use crate::real_sitl;

use real_sitl::{Autopilot, Case, Expect};

/// PX4 boots in a few seconds and SIH is light: three cases at once. (Cascading, which the
/// issue does not ask of PX4, is left out: its touchdowns were the widest, 0.6-1.04 m.) SIH's GPS and baro
/// are noisy (its EKF's height was 0.4-0.8 m off near the deck, its horizontal position up to
/// 0.8 m): the margins are thinner than on ArduPilot (contact down to -0.29 m/s, touchdown up
/// to 1.06 m from the centre, docs/autopilots.md), so a failing case is flown up to twice
/// more, and a pass on a later flight is printed as such, with the earlier failures.
const PX4: Autopilot = Autopilot {
    flag: "--px4",
    env: "RENDEZVOUS_PX4",
    binary: "bin/px4",
    parallel: 3,
    stagger_ms: 500,
    retries: 2,
};

/// PX4 switches to LAND when the daemon hands over, and after its land detector has
/// disarmed it returns to the mode the user last chose (OFFBOARD): either, disarmed.
const LANDED: Expect = Expect::LandedSafely {
    final_modes: &["LAND", "OFFBOARD"],
};

const CASES: &[Case] = &[
    Case {
        name: "centralised, take-off from the ground",
        args: &["--algorithm", "centralised"],
        expect: LANDED,
    },
    Case {
        name: "distributed",
        args: &["--algorithm", "distributed"],
        expect: LANDED,
    },
    Case {
        name: "pilot switches to Hold mid-descent",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/px4/pilot-hold.toml",
        ],
        expect: Expect::Released { mode: "HOLD" },
    },
    // The daemon killed (SIGKILL) descending through 3 m, with COM_OF_LOSS_T 0.3 s and
    // COM_OBL_RC_ACT 5 as docs/deploy.md says: PX4 flies the last setpoint 0.3 s, declares
    // the offboard signal lost and holds (AUTO.LOITER).
    Case {
        name: "killed at 3 m, not restarted: PX4 holds",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/px4/kill-3m.toml",
        ],
        expect: Expect::HeldAfterKill {
            mode: "HOLD",
            min_height_m: 1.0,
            kills: 1,
        },
    },
    Case {
        name: "killed at 3 m, restarted 0.5 s later: lands",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/px4/kill-3m-restart.toml",
        ],
        expect: LANDED,
    },
    Case {
        name: "killed twice in one landing: the third daemon hands over to Hold",
        args: &[
            "--algorithm",
            "centralised",
            "--scenario",
            "sitl/px4/kill-twice.toml",
        ],
        expect: Expect::HeldAfterKill {
            mode: "HOLD",
            min_height_m: 1.0,
            kills: 2,
        },
    },
];

#[test]
fn real_px4_landings() {
    real_sitl::fly_all(&PX4, CASES);
}
