//! Tracks: a plan's states or an input sequence as it goes on the wire — quantised, decimated
//! with interpolation, and coded against a reference the receiver already holds
//! (docs/wire.md, "Tracks").
//!
//! A track is a sequence of frames of 1–4 channels (a plan: east, north position and
//! velocity; an input plan: east and north). Each channel is rounded to its quantum, so the
//! receiver's copy is within half a quantum of the sender's at every **knot**. The knots are
//! every frame of the dense head and every `stride`-th frame after it (and the last); the
//! frames between are interpolated linearly. Each knot is sent as its residual against a
//! prediction both sides can make: the reference track (an earlier track of the sender's that
//! the receiver has acknowledged, moved on by `shift` frames) plus the difference at the knot
//! before, or, past the reference's end, the straight line through the two knots before. A
//! plan that only moves on one step, or is the same plan sent again, is then runs of zero
//! residuals: a few bytes for hundreds of frames.
//!
//! Pure integer arithmetic on both sides: the sender knows to the bit what the receiver
//! reconstructs, and keeps that as the reference for its next track.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Most frames a track carries (20 s at 20 Hz); a longer plan is cut and the receiver
/// extrapolates past its end.
pub const MAX_TRACK_FRAMES: usize = 400;
/// Most channels per frame.
pub const MAX_CHANNELS: usize = 4;
/// Largest quantum [millionths of the channel's unit]: 1 unit.
const MAX_QUANTUM: u32 = 1_000_000;
/// Largest magnitude of a reconstructed value [quanta]: 2⁴⁰ (10⁹ m at 1 mm), so no sum or
/// product of the decoder's arithmetic can overflow.
const MAX_VALUE: i64 = 1 << 40;

/// Which earlier track of the sender's a track is coded against: its plan revision (0 for
/// an input plan) and its first frame's time on the sender's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TrackId {
    pub revision: u32,
    pub t0_us: i64,
}

impl TrackId {
    /// Whether this names a later track than `other`: later start, or the same start and a
    /// later revision.
    pub fn is_newer_than(&self, other: &TrackId) -> bool {
        (self.t0_us, self.revision) > (other.t0_us, other.revision)
    }
}

/// The reference of a coded track: the earlier track, and how many frames this one starts
/// after it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reference {
    pub id: TrackId,
    pub shift: u16,
}

/// A coded track, as the wire carries it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Track {
    /// Frames it stands for.
    pub len: u16,
    /// Each channel's quantum [millionths of its unit: µm, µm/s, µm/s²].
    pub quanta_um: Vec<u32>,
    /// Frames at the start that are all knots (at least the first is).
    pub dense: u16,
    /// Knot spacing after the dense head [frames].
    pub stride: u8,
    pub reference: Option<Reference>,
    /// The residuals: tokens of zero runs and literal knots (docs/wire.md).
    pub code: Vec<u8>,
}

/// Frames as integers of their channels' quanta: what the sender quantised and the receiver
/// reconstructed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frames {
    pub quanta_um: Vec<u32>,
    /// Frame-major: `values[i * channels + c]`.
    pub values: Vec<i64>,
}

/// Why a track could not be coded or decoded.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum TrackError {
    #[error("{0} channels (1 to {MAX_CHANNELS} are allowed)")]
    Channels(usize),
    #[error("{0} frames (at most {MAX_TRACK_FRAMES})")]
    TooLong(usize),
    #[error("quantum {0} µ-units (1 to {MAX_QUANTUM})")]
    Quantum(u32),
    #[error("stride 0")]
    Stride,
    #[error("a value out of range (non-finite, or over 2^40 quanta)")]
    Range,
    #[error("the residual code ends inside a knot")]
    Truncated,
    #[error("the residual code covers {coded} knots, the track has {knots}")]
    Knots { coded: usize, knots: usize },
    #[error("the reference's quanta differ from the track's")]
    ReferenceQuanta,
    /// Bytes, or set padding bits (0), after the last knot's code.
    #[error("{0} bytes (or set padding bits) after the residual code")]
    Trailing(usize),
}

impl Frames {
    pub fn channels(&self) -> usize {
        self.quanta_um.len()
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.values.len() / self.channels().max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    fn frame(&self, i: usize) -> &[i64] {
        let n = self.channels();
        &self.values[i * n..(i + 1) * n]
    }

    /// Frame `i`, channel `c`, in its unit.
    pub fn value(&self, i: usize, c: usize) -> f64 {
        self.values[i * self.channels() + c] as f64 * f64::from(self.quanta_um[c]) * 1e-6
    }

    /// The frames in their units, `N` channels each (missing channels 0: the caller has
    /// checked the count, [`TrackBook::receive`]).
    pub fn rows<const N: usize>(&self) -> impl Iterator<Item = [f64; N]> + '_ {
        let n = self.channels().max(1);
        self.values.chunks_exact(n).map(move |f| {
            std::array::from_fn(|c| {
                f.get(c)
                    .zip(self.quanta_um.get(c))
                    .map_or(0.0, |(v, q)| *v as f64 * f64::from(*q) * 1e-6)
            })
        })
    }

    /// Rounds `frames` (each of `quanta_um.len()` values, in their units) to the quanta.
    pub fn quantise<'a>(
        frames: impl IntoIterator<Item = &'a [f64]>,
        quanta_um: &[u32],
    ) -> Result<Self, TrackError> {
        check_quanta(quanta_um)?;
        let mut values = Vec::new();
        for f in frames {
            if f.len() != quanta_um.len() {
                return Err(TrackError::Channels(f.len()));
            }
            for (x, q) in f.iter().zip(quanta_um) {
                let v = (x / (f64::from(*q) * 1e-6)).round();
                if !(v.is_finite() && v.abs() <= MAX_VALUE as f64) {
                    return Err(TrackError::Range);
                }
                values.push(v as i64);
            }
        }
        let out = Self {
            quanta_um: quanta_um.to_vec(),
            values,
        };
        if out.len() > MAX_TRACK_FRAMES {
            return Err(TrackError::TooLong(out.len()));
        }
        Ok(out)
    }

    /// The first `n` frames.
    pub fn truncated(&self, n: usize) -> Self {
        let keep = n.min(self.len()) * self.channels();
        Self {
            quanta_um: self.quanta_um.clone(),
            values: self.values[..keep].to_vec(),
        }
    }
}

fn check_quanta(quanta_um: &[u32]) -> Result<(), TrackError> {
    if quanta_um.is_empty() || quanta_um.len() > MAX_CHANNELS {
        return Err(TrackError::Channels(quanta_um.len()));
    }
    if let Some(q) = quanta_um.iter().find(|q| !(1..=MAX_QUANTUM).contains(*q)) {
        return Err(TrackError::Quantum(*q));
    }
    Ok(())
}

/// The knot indices of a track of `len` frames: all of the dense head, then every `stride`-th
/// frame, and the last.
fn knots(len: usize, dense: usize, stride: usize) -> Vec<usize> {
    let dense = dense.clamp(1, len.max(1)).min(len);
    let mut k: Vec<usize> = (0..dense).collect();
    if len > dense {
        let mut i = dense - 1 + stride;
        while i < len - 1 {
            k.push(i);
            i += stride;
        }
        k.push(len - 1);
    }
    k
}

/// The reference as the predictor sees it: its frames, `shift` frames on.
struct Prior<'a> {
    frames: &'a Frames,
    shift: usize,
}

impl Prior<'_> {
    fn at(&self, i: usize, c: usize) -> Option<i64> {
        let j = i + self.shift;
        (j < self.frames.len()).then(|| self.frames.frame(j)[c])
    }
}

/// The prediction of channel `c` at knot frame `i`, from the knots already reconstructed
/// (`prev`: the last two, newest first) and the reference. Both sides compute it alike.
fn predict(c: usize, i: usize, prev: &[(usize, &[i64])], prior: Option<&Prior>) -> i64 {
    if let Some(r) = prior.and_then(|p| p.at(i, c)) {
        // The reference, carrying the difference at the knot before.
        let carried = prev
            .first()
            .and_then(|(j, v)| prior.and_then(|p| p.at(*j, c)).map(|rj| v[c] - rj))
            .unwrap_or(0);
        return r + carried;
    }
    match prev {
        [] => 0,
        [(_, v)] => v[c],
        [(i1, v1), (i2, v2), ..] => {
            let slope = (v1[c] - v2[c]) * (i - i1) as i64;
            v1[c] + slope.div_euclid((i1 - i2) as i64)
        }
    }
}

/// Linear interpolation between knots `a` and `b` at frame `i`, rounded half up.
fn interpolate(a: (usize, i64), b: (usize, i64), i: usize) -> i64 {
    let span = (b.0 - a.0) as i64;
    a.1 + ((b.1 - a.1) * (i - a.0) as i64 * 2 + span).div_euclid(2 * span)
}

/// The frames a receiver reconstructs from `frames`' values at `knots` (the others
/// interpolated).
fn fill(knots: &[usize], knot_values: &[i64], len: usize, channels: usize) -> Vec<i64> {
    let mut out = vec![0; len * channels];
    for w in 0..knots.len() {
        let (i, v) = (knots[w], &knot_values[w * channels..(w + 1) * channels]);
        out[i * channels..(i + 1) * channels].copy_from_slice(v);
        if w + 1 < knots.len() {
            let (j, u) = (
                knots[w + 1],
                &knot_values[(w + 1) * channels..(w + 2) * channels],
            );
            for f in i + 1..j {
                for c in 0..channels {
                    out[f * channels + c] = interpolate((i, v[c]), (j, u[c]), f);
                }
            }
        }
    }
    out
}

impl Track {
    /// Codes `frames` with knots every frame of the first `dense` and every `stride`-th after,
    /// against `reference` (the receiver's copy of an earlier track, `shift` frames before
    /// this one) if given and of the same quanta. Returns the track and the frames the
    /// receiver will reconstruct from it.
    pub fn encode(
        frames: &Frames,
        dense: usize,
        stride: usize,
        reference: Option<(Reference, &Frames)>,
    ) -> Result<(Track, Frames), TrackError> {
        check_quanta(&frames.quanta_um)?;
        let (len, n) = (frames.len(), frames.channels());
        if len > MAX_TRACK_FRAMES {
            return Err(TrackError::TooLong(len));
        }
        if stride == 0 || stride > usize::from(u8::MAX) {
            return Err(TrackError::Stride);
        }
        let dense = dense.min(len).max(1);
        let reference = reference.filter(|(_, f)| f.quanta_um == frames.quanta_um);
        let prior = reference.map(|(r, f)| Prior {
            frames: f,
            shift: usize::from(r.shift),
        });
        let ks = knots(len, dense, stride);
        let mut residuals = Vec::with_capacity(ks.len() * n);
        for (w, &i) in ks.iter().enumerate() {
            let prev: Vec<(usize, &[i64])> = (w.saturating_sub(2)..w)
                .rev()
                .map(|p| (ks[p], frames.frame(ks[p])))
                .collect();
            for c in 0..n {
                residuals.push(frames.frame(i)[c] - predict(c, i, &prev, prior.as_ref()));
            }
        }
        let code = code(&residuals, n);
        let knot_values: Vec<i64> = ks.iter().flat_map(|&i| frames.frame(i).to_vec()).collect();
        let received = Frames {
            quanta_um: frames.quanta_um.clone(),
            values: fill(&ks, &knot_values, len, n),
        };
        let track = Track {
            len: len as u16,
            quanta_um: frames.quanta_um.clone(),
            dense: dense as u16,
            stride: stride as u8,
            reference: reference.map(|(r, _)| r),
            code,
        };
        Ok((track, received))
    }

    /// The largest difference [quanta, any channel] between `frames` and what a track of
    /// this decimation would reconstruct of them (0 at stride 1).
    pub fn interpolation_error(frames: &Frames, dense: usize, stride: usize) -> i64 {
        let (len, n) = (frames.len(), frames.channels());
        if len == 0 || stride == 0 {
            return 0;
        }
        let ks = knots(len, dense, stride);
        let knot_values: Vec<i64> = ks.iter().flat_map(|&i| frames.frame(i).to_vec()).collect();
        fill(&ks, &knot_values, len, n)
            .iter()
            .zip(&frames.values)
            .map(|(a, b)| (a - b).abs())
            .max()
            .unwrap_or(0)
    }

    /// Decodes the track against the receiver's copy of its reference (`None` when it has
    /// none; the caller looks it up by [`Track::reference`]).
    pub fn decode(&self, reference: Option<&Frames>) -> Result<Frames, TrackError> {
        check_quanta(&self.quanta_um)?;
        let (len, n) = (usize::from(self.len), self.quanta_um.len());
        if len > MAX_TRACK_FRAMES {
            return Err(TrackError::TooLong(len));
        }
        if self.stride == 0 {
            return Err(TrackError::Stride);
        }
        let prior = match (self.reference, reference) {
            (Some(r), Some(f)) => {
                if f.quanta_um != self.quanta_um {
                    return Err(TrackError::ReferenceQuanta);
                }
                Some(Prior {
                    frames: f,
                    shift: usize::from(r.shift),
                })
            }
            _ => None,
        };
        let ks = knots(len, usize::from(self.dense), usize::from(self.stride));
        // Exactly `n` residuals per knot, or an error.
        let residuals = decode_code(&self.code, n, ks.len())?;
        let mut values: Vec<i64> = Vec::with_capacity(residuals.len());
        for (w, &i) in ks.iter().enumerate() {
            let prev: Vec<(usize, &[i64])> = (w.saturating_sub(2)..w)
                .rev()
                .map(|p| (ks[p], &values[p * n..(p + 1) * n]))
                .collect();
            let mut knot = [0i64; MAX_CHANNELS];
            for (c, slot) in knot.iter_mut().enumerate().take(n) {
                let v = predict(c, i, &prev, prior.as_ref())
                    .checked_add(residuals[w * n + c])
                    .filter(|v| v.abs() <= MAX_VALUE)
                    .ok_or(TrackError::Range)?;
                *slot = v;
            }
            values.extend_from_slice(&knot[..n]);
        }
        Ok(Frames {
            quanta_um: self.quanta_um.clone(),
            values: fill(&ks, &values, len, n),
        })
    }
}

/// How many tracks each side keeps of its own (as the peer reconstructed them) and of the
/// peer's. A reference is the newest track the peer has acknowledged, so the receiver must
/// still hold it a round trip after acknowledging it: at one new track per 50 ms step
/// (the boat's announcements), 80 cover a 4 s round trip, beyond the lost-link limits.
const KEEP: usize = 80;

/// One direction's tracks of a session: ours as the peer holds them and which of them it has
/// acknowledged, and the peer's as we hold them.
#[derive(Clone, Debug, Default)]
pub struct TrackBook {
    sent: std::collections::VecDeque<(TrackId, Frames)>,
    acked: Option<TrackId>,
    /// The track last sent whole (against an acknowledged reference or none), and when.
    whole: Option<(TrackId, i64)>,
    got: std::collections::VecDeque<(TrackId, Frames)>,
}

impl TrackBook {
    /// The reference for our track `id`, sent at `now_us`: itself when it went out whole
    /// less than `patience_us` ago (a copy sent again: the peer most likely holds it, and
    /// if that copy was lost the next whole one follows after the patience); else the
    /// newest of ours the peer acknowledged, moved on by the whole steps of `ts_us` between
    /// the two, if it still overlaps.
    pub fn reference(
        &self,
        id: TrackId,
        ts_us: i64,
        now_us: i64,
        patience_us: i64,
    ) -> Option<(Reference, &Frames)> {
        if let Some((w, at)) = self.whole
            && w == id
            && now_us.saturating_sub(at) < patience_us
            && let Some((_, frames)) = self.sent.iter().find(|(i, _)| *i == id)
        {
            return Some((Reference { id, shift: 0 }, frames));
        }
        let acked = self.acked?;
        let (_, frames) = self.sent.iter().find(|(i, _)| *i == acked)?;
        let dt = id.t0_us.checked_sub(acked.t0_us)?;
        if dt < 0 || ts_us <= 0 {
            return None;
        }
        let shift = (dt + ts_us / 2) / ts_us;
        (shift < frames.len() as i64 && shift <= i64::from(u16::MAX)).then_some((
            Reference {
                id: acked,
                shift: shift as u16,
            },
            frames,
        ))
    }

    /// Records what the peer will hold of our track `id`, sent at `now_us`, coded against
    /// `reference`.
    pub fn sent(&mut self, id: TrackId, frames: Frames, reference: Option<TrackId>, now_us: i64) {
        if reference.is_none_or(|r| r != id || self.acked == Some(id)) {
            self.whole = Some((id, now_us));
        }
        keep(&mut self.sent, id, frames);
    }

    /// The peer says it holds `have` (the newest of ours): later tracks are coded against it.
    pub fn acknowledged(&mut self, have: Option<TrackId>) {
        let Some(have) = have else { return };
        if self.sent.iter().any(|(i, _)| *i == have)
            && self.acked.is_none_or(|a| have.is_newer_than(&a))
        {
            self.acked = Some(have);
        }
    }

    /// Decodes the peer's track `id`, which must have `channels` channels, against the
    /// reference it names and keeps it.
    pub fn receive(
        &mut self,
        id: TrackId,
        track: &Track,
        channels: usize,
    ) -> Result<Frames, super::WireError> {
        if track.quanta_um.len() != channels {
            return Err(TrackError::Channels(track.quanta_um.len()).into());
        }
        let reference = match track.reference {
            Some(r) => Some(
                self.got
                    .iter()
                    .find(|(i, _)| *i == r.id)
                    .map(|(_, f)| f)
                    .ok_or(super::WireError::Reference(r.id))?,
            ),
            None => None,
        };
        let frames = track.decode(reference)?;
        keep(&mut self.got, id, frames.clone());
        Ok(frames)
    }

    /// The newest of the peer's tracks we hold: what we acknowledge.
    pub fn have(&self) -> Option<TrackId> {
        self.got
            .iter()
            .map(|(i, _)| *i)
            .reduce(|a, b| if b.is_newer_than(&a) { b } else { a })
    }
}

/// Keeps `frames` as track `id` (replacing a copy of the same), dropping the oldest past
/// [`KEEP`].
fn keep(book: &mut std::collections::VecDeque<(TrackId, Frames)>, id: TrackId, frames: Frames) {
    book.retain(|(i, _)| *i != id);
    if book.len() == KEEP {
        book.pop_front();
    }
    book.push_back((id, frames));
}

/// The residual code (docs/wire.md, "Tracks"): a bit stream, most significant bit first.
/// Per knot, a `1` bit and its channels' residuals, each zigzag-mapped and Rice-coded with a
/// parameter each channel adapts from its recent magnitudes; or a `0` bit and the
/// Elias-gamma count of all-zero knots from there. Residuals of a millimetre or two cost
/// two or three bits, and a track that only repeats its reference a few bytes.
fn code(residuals: &[i64], n: usize) -> Vec<u8> {
    let knots: Vec<&[i64]> = residuals.chunks(n).collect();
    let mut out = BitWriter::default();
    let mut rice = [Rice::default(); MAX_CHANNELS];
    let mut w = 0;
    while w < knots.len() {
        let run = knots[w..]
            .iter()
            .take_while(|k| k.iter().all(|&r| r == 0))
            .count();
        if run > 0 {
            out.bit(false);
            out.gamma(run as u64);
            w += run;
            continue;
        }
        out.bit(true);
        for (c, &r) in knots[w].iter().enumerate() {
            rice[c].write(&mut out, zigzag(r));
        }
        w += 1;
    }
    out.bytes
}

fn decode_code(bytes: &[u8], n: usize, knots: usize) -> Result<Vec<i64>, TrackError> {
    let mut out = Vec::with_capacity(knots * n);
    let mut input = BitReader { bytes, at: 0 };
    let mut rice = [Rice::default(); MAX_CHANNELS];
    let mut coded = 0usize;
    while coded < knots {
        if input.bit()? {
            for r in rice.iter_mut().take(n) {
                let v = unzigzag(r.read(&mut input)?);
                if v.unsigned_abs() > 2 * MAX_VALUE as u64 {
                    return Err(TrackError::Range);
                }
                out.push(v);
            }
            coded += 1;
        } else {
            let run = input.gamma()?;
            if run > (knots - coded) as u64 {
                return Err(TrackError::Knots {
                    coded: coded.saturating_add(run as usize),
                    knots,
                });
            }
            out.resize(out.len() + run as usize * n, 0);
            coded += run as usize;
        }
    }
    // Only the last byte's padding may follow, and it is zeros.
    if input.at.div_ceil(8) != bytes.len() {
        return Err(TrackError::Trailing(bytes.len() - input.at.div_ceil(8)));
    }
    if !input.at.is_multiple_of(8) && bytes[input.at / 8] & (0xff >> (input.at % 8)) != 0 {
        return Err(TrackError::Trailing(0));
    }
    Ok(out)
}

/// An adaptive Rice coder of one channel: the parameter is the bit length of the running
/// mean of the values coded (a quarter weight on each new one).
#[derive(Clone, Copy, Debug)]
struct Rice {
    /// Four times the running mean.
    mean4: u64,
}

impl Default for Rice {
    fn default() -> Self {
        Self { mean4: 4 }
    }
}

/// Unary quotients this long are escapes: the value follows as its bit length and bits.
const ESCAPE: u64 = 20;

impl Rice {
    fn k(&self) -> u32 {
        ((self.mean4 >> 2) + 1).ilog2()
    }

    fn update(&mut self, z: u64) {
        self.mean4 = (self.mean4 - (self.mean4 >> 2)).saturating_add(z.min(1 << 42));
    }

    fn write(&mut self, out: &mut BitWriter, z: u64) {
        let k = self.k();
        let q = z >> k;
        if q < ESCAPE {
            for _ in 0..q {
                out.bit(true);
            }
            out.bit(false);
            out.bits(z, k);
        } else {
            for _ in 0..ESCAPE {
                out.bit(true);
            }
            let len = 64 - z.leading_zeros();
            out.bits(u64::from(len), 6);
            out.bits(z, len);
        }
        self.update(z);
    }

    fn read(&mut self, input: &mut BitReader) -> Result<u64, TrackError> {
        let k = self.k();
        let mut q = 0;
        while q < ESCAPE && input.bit()? {
            q += 1;
        }
        let z = if q < ESCAPE {
            (q << k) | input.bits(k)?
        } else {
            let len = input.bits(6)? as u32;
            input.bits(len)?
        };
        self.update(z);
        Ok(z)
    }
}

#[derive(Default)]
struct BitWriter {
    bytes: Vec<u8>,
    /// Bits used of the last byte (0: a new byte starts).
    used: u32,
}

impl BitWriter {
    fn bit(&mut self, b: bool) {
        if self.used == 0 {
            self.bytes.push(0);
        }
        if b {
            // Invariant: a byte was pushed above when none was open.
            let last = self.bytes.len() - 1;
            self.bytes[last] |= 0x80 >> self.used;
        }
        self.used = (self.used + 1) % 8;
    }

    /// The low `n` bits of `v`, most significant first.
    fn bits(&mut self, v: u64, n: u32) {
        for i in (0..n).rev() {
            self.bit((v >> i) & 1 == 1);
        }
    }

    /// Elias gamma of `v` ≥ 1.
    fn gamma(&mut self, v: u64) {
        let len = 64 - v.leading_zeros();
        self.bits(0, len - 1);
        self.bits(v, len);
    }
}

struct BitReader<'a> {
    bytes: &'a [u8],
    /// Bits read.
    at: usize,
}

impl BitReader<'_> {
    fn bit(&mut self) -> Result<bool, TrackError> {
        let byte = self.bytes.get(self.at / 8).ok_or(TrackError::Truncated)?;
        let b = byte & (0x80 >> (self.at % 8)) != 0;
        self.at += 1;
        Ok(b)
    }

    fn bits(&mut self, n: u32) -> Result<u64, TrackError> {
        let mut v = 0;
        for _ in 0..n {
            v = (v << 1) | u64::from(self.bit()?);
        }
        Ok(v)
    }

    fn gamma(&mut self) -> Result<u64, TrackError> {
        let mut zeros = 0;
        while !self.bit()? {
            zeros += 1;
            if zeros > 16 {
                return Err(TrackError::Range);
            }
        }
        Ok((1 << zeros) | self.bits(zeros)?)
    }
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(values: &[[f64; 2]], q: [u32; 2]) -> Frames {
        Frames::quantise(values.iter().map(|f| f.as_slice()), &q).unwrap()
    }

    #[test]
    fn zigzag_round_trips() {
        for v in [0, 1, -1, 63, -64, 1 << 40, -(1 << 40), i64::MAX >> 1] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
    }

    #[test]
    fn a_smooth_track_round_trips_within_half_a_quantum() {
        let xs: Vec<[f64; 2]> = (0..260)
            .map(|k| {
                let t = k as f64 * 0.05;
                [30.0 * (1.0 - (-t / 3.0).exp()), 0.4 * t.sin()]
            })
            .collect();
        let f = frames(&xs, [1000, 1000]);
        let (track, received) = Track::encode(&f, 260, 1, None).unwrap();
        assert_eq!(track.decode(None).unwrap(), received);
        assert_eq!(
            received, f,
            "stride 1 reconstructs the quantised frames exactly"
        );
        for (k, x) in xs.iter().enumerate() {
            for (c, v) in x.iter().enumerate() {
                assert!((received.value(k, c) - v).abs() <= 0.5e-3 + 1e-12);
            }
        }
        // Second differences of a smooth curve at 1 mm: about one byte per value.
        assert!(track.code.len() < 260 * 2 + 8, "{} bytes", track.code.len());
    }

    #[test]
    fn the_same_track_moved_on_is_a_few_bytes() {
        let xs: Vec<[f64; 2]> = (0..300).map(|k| [k as f64 * 0.1, 2.0]).collect();
        let f0 = frames(&xs[..260], [1000, 1000]);
        let f1 = frames(&xs[5..265], [1000, 1000]);
        let (_, held) = Track::encode(&f0, 260, 1, None).unwrap();
        let r = Reference {
            id: TrackId {
                revision: 3,
                t0_us: 0,
            },
            shift: 5,
        };
        let (track, received) = Track::encode(&f1, 260, 1, Some((r, &held))).unwrap();
        assert!(track.code.len() <= 3, "{:?}", track.code);
        assert_eq!(track.decode(Some(&held)).unwrap(), received);
        assert_eq!(received, f1);
    }

    #[test]
    fn decimation_interpolates_between_knots() {
        let xs: Vec<[f64; 2]> = (0..100).map(|k| [k as f64 * 0.02, -(k as f64)]).collect();
        let f = frames(&xs, [1000, 1000]);
        assert_eq!(Track::interpolation_error(&f, 10, 8), 0, "a straight line");
        let (track, received) = Track::encode(&f, 10, 8, None).unwrap();
        assert_eq!(received, f);
        assert_eq!(track.decode(None).unwrap(), f);
    }

    #[test]
    fn bad_codes_are_refused_by_name() {
        let f = frames(&[[1.0, 2.0], [1.5, 2.5], [2.0, 3.0]], [1000, 1000]);
        let (track, _) = Track::encode(&f, 3, 1, None).unwrap();
        let cut = Track {
            code: track.code[..track.code.len() / 2].to_vec(),
            ..track.clone()
        };
        assert_eq!(cut.decode(None), Err(TrackError::Truncated));
        let long = Track {
            code: [track.code.clone(), vec![0]].concat(),
            ..track.clone()
        };
        assert_eq!(long.decode(None), Err(TrackError::Trailing(1)));
        let overrun = Track {
            len: 2,
            ..track.clone()
        };
        assert!(
            matches!(overrun.decode(None), Err(TrackError::Trailing(_))),
            "{:?}",
            overrun.decode(None)
        );
        // A zero run past the last knot.
        let mut w = BitWriter::default();
        w.bit(false);
        w.gamma(9);
        let run = Track {
            code: w.bytes,
            ..track.clone()
        };
        assert!(matches!(run.decode(None), Err(TrackError::Knots { .. })));
        let huge = Track {
            len: 500,
            ..track.clone()
        };
        assert_eq!(huge.decode(None), Err(TrackError::TooLong(500)));
        let q0 = Track {
            quanta_um: vec![0, 1000],
            ..track.clone()
        };
        assert_eq!(q0.decode(None), Err(TrackError::Quantum(0)));
        // A literal knot whose first residual escapes to 63 bits: past any value's range.
        let mut w = BitWriter::default();
        w.bit(true);
        w.bits(u64::MAX, ESCAPE as u32);
        w.bits(63, 6);
        w.bits(u64::MAX, 63);
        let wild = Track {
            code: w.bytes,
            len: 1,
            ..track
        };
        assert_eq!(wild.decode(None), Err(TrackError::Range));
    }
}
