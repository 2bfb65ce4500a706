//! The link budget of a serial line to the autopilot: what the drone daemon's own stream and
//! the telemetry it asks for need, in bytes a second each way, against what the line carries.
//!
//! A UART at `baud` carries baud/10 bytes a second each way (8N1: a start bit, eight data
//! bits, a stop bit), both ways at once. A MAVLink 2 frame is its payload (trailing zeros
//! trimmed on the wire, so the full payload is the most) plus 12 bytes (10 of header, 2 of
//! checksum), plus 13 when signed. The daemon counts only what it asks for and sends:
//!
//! | way | what | rate |
//! |---|---|---|
//! | in | LOCAL_POSITION_NED, ATTITUDE | the telemetry rate (50 Hz asked) |
//! | in | EXTENDED_SYS_STATE | 5 Hz |
//! | in | HEARTBEAT, TIMESYNC (the answer to ours) | 1 Hz |
//! | out | SET_ATTITUDE_TARGET | the control rate 1/Ts |
//! | out | HEARTBEAT, TIMESYNC (the round trip's request, `mission::latency`) | 1 Hz |
//!
//! The autopilot's other streams (its SRn_ or MAV_n_ defaults) come on top and are not the
//! daemon's to set; it measures what arrives and reports it beside the need. When the need
//! would take more than [`USABLE_FRACTION`] of the line, the daemon asks for a lower
//! telemetry rate, down to [`floor_hz`] (the control rate: below it steps would run on
//! repeated measurements); when even the floor does not fit, or its own stream does not, it
//! refuses to take control and names the numbers.

use mavlink::dialects::ardupilotmega as dialect;
use serde::Serialize;

/// The most of a line's bytes the daemon's need may take; the rest is for the autopilot's
/// other streams, parameter replies and the odd burst.
pub const USABLE_FRACTION: f64 = 0.8;

/// MAVLink 2 bytes besides the payload: 10 of header, 2 of checksum.
const FRAME_OVERHEAD: usize = 12;
/// A signature's bytes.
const SIGNATURE: usize = 13;

/// Bytes a second a line at `baud` carries each way (8N1).
pub fn line_bytes_per_s(baud: u32) -> f64 {
    f64::from(baud) / 10.0
}

/// A frame's bytes on the wire at most, for a payload of `payload` bytes.
fn frame(payload: usize, signed: bool) -> f64 {
    (payload + FRAME_OVERHEAD + if signed { SIGNATURE } else { 0 }) as f64
}

/// The lowest telemetry rate the daemon flies with [Hz]: one measurement a control step.
pub fn floor_hz(control_rate_hz: f64) -> f64 {
    control_rate_hz
}

/// The figures of a budget, as `uav --json` reports them (`link_budget`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LinkBudget {
    pub baud: u32,
    /// What the line carries each way [bytes/s].
    pub line_bytes_per_s: f64,
    /// What the daemon may use of it each way ([`USABLE_FRACTION`]) [bytes/s].
    pub usable_bytes_per_s: f64,
    /// The telemetry rate the daemon asks for [Hz] (lowered from the 50 Hz it wants when
    /// that does not fit).
    pub telemetry_rate_hz: f64,
    /// The lowest rate it would fly with [Hz].
    pub telemetry_floor_hz: f64,
    /// What the telemetry it asks for needs, in [bytes/s].
    pub need_in_bytes_per_s: f64,
    /// What its own stream needs, out [bytes/s].
    pub need_out_bytes_per_s: f64,
    /// The rate was lowered to fit.
    pub lowered: bool,
}

/// Why the daemon will not fly over a line.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BudgetRefusal {
    #[error(
        "the {baud} baud line carries {usable:.0} of its {line:.0} bytes/s for the daemon, but \
         its telemetry at the {floor_hz:.0} Hz floor needs {need:.0} bytes/s in"
    )]
    TelemetryFloor {
        baud: u32,
        line: f64,
        usable: f64,
        floor_hz: f64,
        need: f64,
    },
    #[error(
        "the {baud} baud line carries {usable:.0} of its {line:.0} bytes/s for the daemon, but \
         its setpoint stream at {control_hz:.0} Hz needs {need:.0} bytes/s out"
    )]
    Stream {
        baud: u32,
        line: f64,
        usable: f64,
        control_hz: f64,
        need: f64,
    },
}

/// What the telemetry the daemon asks for needs at `rate_hz` [bytes/s in].
pub fn need_in(rate_hz: f64, landed_state_hz: f64, signed: bool) -> f64 {
    let f = |p| frame(p, signed);
    rate_hz
        * (f(dialect::LOCAL_POSITION_NED_DATA::ENCODED_LEN)
            + f(dialect::ATTITUDE_DATA::ENCODED_LEN))
        + landed_state_hz
            * (f(dialect::EXTENDED_SYS_STATE_DATA::ENCODED_LEN)
                + f(dialect::ESTIMATOR_STATUS_DATA::ENCODED_LEN))
        + f(dialect::HEARTBEAT_DATA::ENCODED_LEN)
        + f(dialect::TIMESYNC_DATA::ENCODED_LEN)
}

/// What the daemon's own stream needs at `control_hz` [bytes/s out].
pub fn need_out(control_hz: f64, signed: bool) -> f64 {
    control_hz * frame(dialect::SET_ATTITUDE_TARGET_DATA::ENCODED_LEN, signed)
        + frame(dialect::HEARTBEAT_DATA::ENCODED_LEN, signed)
        + frame(dialect::TIMESYNC_DATA::ENCODED_LEN, signed)
}

/// The budget of a line at `baud`: the telemetry rate to ask for (`wanted_hz` if it fits,
/// else the highest that does, in whole hertz, no lower than the floor), or why it cannot fly.
pub fn plan(
    baud: u32,
    signed: bool,
    wanted_hz: f64,
    landed_state_hz: f64,
    control_hz: f64,
) -> Result<LinkBudget, BudgetRefusal> {
    let line = line_bytes_per_s(baud);
    let usable = USABLE_FRACTION * line;
    let out = need_out(control_hz, signed);
    if out > usable {
        return Err(BudgetRefusal::Stream {
            baud,
            line,
            usable,
            control_hz,
            need: out,
        });
    }
    let floor = floor_hz(control_hz);
    let fits = |hz: f64| need_in(hz, landed_state_hz, signed) <= usable;
    if !fits(floor) {
        return Err(BudgetRefusal::TelemetryFloor {
            baud,
            line,
            usable,
            floor_hz: floor,
            need: need_in(floor, landed_state_hz, signed),
        });
    }
    let rate = if fits(wanted_hz) {
        wanted_hz
    } else {
        let per_hz = need_in(1.0, 0.0, signed) - need_in(0.0, 0.0, signed);
        let spare = usable - need_in(0.0, landed_state_hz, signed);
        (spare / per_hz).floor().clamp(floor, wanted_hz)
    };
    Ok(LinkBudget {
        baud,
        line_bytes_per_s: line,
        usable_bytes_per_s: usable,
        telemetry_rate_hz: rate,
        telemetry_floor_hz: floor,
        need_in_bytes_per_s: need_in(rate, landed_state_hz, signed),
        need_out_bytes_per_s: out,
        lowered: rate < wanted_hz,
    })
}

/// A UART's transmit side as a line model: bytes leave at the line's rate, from a buffer of
/// `capacity` bytes. A frame offered when the buffer has no room for it is dropped whole, as
/// ArduPilot's and PX4's MAVLink drop a stream message when the port's free space is short
/// (neither blocks its loop on a full UART). Times are the caller's clock [s].
#[derive(Clone, Copy, Debug)]
pub struct UartTx {
    rate_bytes_per_s: f64,
    capacity_bytes: f64,
    /// When the last byte queued so far leaves [s].
    free_at_s: f64,
}

impl UartTx {
    /// A line at `baud` with a transmit buffer of `capacity_bytes` (`usize::MAX`: a queue
    /// that never drops, a sender that waits instead).
    pub fn new(baud: u32, capacity_bytes: usize) -> Self {
        Self {
            rate_bytes_per_s: line_bytes_per_s(baud),
            capacity_bytes: capacity_bytes as f64,
            free_at_s: f64::NEG_INFINITY,
        }
    }

    /// A frame of `n` bytes offered at `now_s`: when its last byte has left [s], or `None`
    /// when the bytes already queued leave no room for it (dropped).
    pub fn offer(&mut self, now_s: f64, n: usize) -> Option<f64> {
        let start = self.free_at_s.max(now_s);
        let queued = (start - now_s) * self.rate_bytes_per_s;
        if queued + n as f64 > self.capacity_bytes {
            return None;
        }
        self.free_at_s = start + n as f64 / self.rate_bytes_per_s;
        Some(self.free_at_s)
    }
}

/// The device and baud rate of a `serial:PATH:BAUD` connection string; `None` for any
/// other link (or a rate that is not a number).
pub fn serial_device(address: &str) -> Option<(&str, u32)> {
    let (path, baud) = address.strip_prefix("serial:")?.rsplit_once(':')?;
    Some((path, baud.parse().ok()?))
}

/// The baud rate of a `serial:PATH:BAUD` connection string; `None` for any other link.
pub fn serial_baud(address: &str) -> Option<u32> {
    serial_device(address).map(|(_, baud)| baud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uart_sends_at_its_rate_and_drops_what_its_buffer_cannot_hold() {
        // 115 200 baud: 11 520 bytes a second; a 1 000-byte buffer.
        let mut tx = UartTx::new(115_200, 1_000);
        let first = tx.offer(0.0, 576).unwrap();
        assert!((first - 0.05).abs() < 1e-12, "{first}");
        // 576 bytes queued: 400 more fit, 500 would not.
        assert!(tx.offer(0.0, 500).is_none());
        let second = tx.offer(0.0, 400).unwrap();
        assert!((second - 976.0 / 11_520.0).abs() < 1e-12);
        // Once the line has drained, a frame leaves after its own bytes only.
        let later = tx.offer(1.0, 115).unwrap();
        assert!((later - (1.0 + 115.0 / 11_520.0)).abs() < 1e-12);
        // A queue without a limit never drops: it only waits.
        let mut queue = UartTx::new(57_600, usize::MAX);
        let last = (0..100).map(|_| queue.offer(0.0, 576).unwrap()).last();
        assert!((last.unwrap() - 10.0).abs() < 1e-9);
    }

    const WANT: f64 = 50.0;
    const LANDED: f64 = 5.0;
    const CONTROL: f64 = 20.0;

    #[test]
    fn frames_are_their_payload_and_twelve_bytes() {
        // LOCAL_POSITION_NED and ATTITUDE: 28-byte payloads, 40 bytes a frame; 50 Hz each,
        // EXTENDED_SYS_STATE (2) and the estimator's report (ESTIMATOR_STATUS, 42: the larger
        // of it and ArduPilot's EKF_STATUS_REPORT) at 5 Hz, HEARTBEAT (9) and TIMESYNC (18,
        // with its target extension) at 1 Hz.
        assert_eq!(
            need_in(WANT, LANDED, false),
            50.0 * 80.0 + 5.0 * (14.0 + 54.0) + 21.0 + 30.0
        );
        // SET_ATTITUDE_TARGET with its thrust_body extension: 51 bytes, 63 a frame.
        assert_eq!(need_out(CONTROL, false), 20.0 * 63.0 + 21.0 + 30.0);
        assert_eq!(
            need_in(WANT, LANDED, true),
            50.0 * 106.0 + 5.0 * (27.0 + 67.0) + 34.0 + 43.0
        );
    }

    /// What the arithmetic gives at the rates a TELEM port is set to, and the test holds it.
    #[test]
    fn the_budget_at_the_usual_baud_rates() {
        let at = |baud, signed| plan(baud, signed, WANT, LANDED, CONTROL);
        // 921 600 and 115 200: 50 Hz fits (4 391 of 73 728 and of 9 216 bytes/s).
        for baud in [921_600, 115_200] {
            let b = at(baud, false).unwrap();
            assert_eq!((b.telemetry_rate_hz, b.lowered), (50.0, false), "{b:?}");
        }
        assert_eq!(at(115_200, false).unwrap().need_in_bytes_per_s, 4391.0);
        // 57 600: 4 608 usable; unsigned 4 391 fits, signed (5 847) does not: lowered to 38 Hz.
        assert!(!at(57_600, false).unwrap().lowered);
        let signed = at(57_600, true).unwrap();
        assert_eq!(
            (signed.telemetry_rate_hz, signed.lowered),
            (38.0, true),
            "{signed:?}"
        );
        assert!(signed.need_in_bytes_per_s <= signed.usable_bytes_per_s);
        // 38 400: 3 072 usable: lowered to 33 Hz unsigned; signed, 20 Hz needs 2 667: 23 Hz.
        assert_eq!(at(38_400, false).unwrap().telemetry_rate_hz, 33.0);
        assert_eq!(at(38_400, true).unwrap().telemetry_rate_hz, 23.0);
        // 19 200: 1 536 usable: the floor's 1 991 does not fit (the stream's 1 311 would).
        assert!(matches!(
            at(19_200, false),
            Err(BudgetRefusal::TelemetryFloor { need, .. }) if need == 1991.0
        ));
        // 9 600: 768 usable, the stream alone needs 1 311.
        let e = at(9_600, false).unwrap_err();
        assert!(matches!(e, BudgetRefusal::Stream { .. }), "{e}");
        assert!(e.to_string().contains("1311 bytes/s out"), "{e}");
    }

    #[test]
    fn only_serial_links_have_a_baud_rate() {
        assert_eq!(serial_baud("serial:/dev/ttyAMA0:921600"), Some(921_600));
        assert_eq!(serial_baud("serial:/tmp/x/drone.pty:57600"), Some(57_600));
        assert_eq!(serial_baud("udpin:0.0.0.0:14540"), None);
        assert_eq!(serial_baud("serial:/dev/ttyACM0"), None);
        assert_eq!(
            serial_device("serial:/dev/ttyAMA0:921600"),
            Some(("/dev/ttyAMA0", 921_600))
        );
    }
}
