//! The link's wire form: one authenticated frame per scan (kind 1), object list (kind 2, its
//! body in [`crate::objects`]) or collision warning (kind 3, [`crate::warning`]). Little-endian, fixed layout, no allocation to encode or decode
//! (decoding writes straight into a loaned `LaserScan`).
//!
//! ```text
//! offset size  field
//!      0    4  magic "SWLK"
//!      4    1  version (3)
//!      5    1  kind (1 = scan, 2 = object list, 3 = collision warning)
//!      6    2  body flags: bit 0 ranges as f32 (else u16 mm), bit 1 intensities (f32), bit 2 beam flags (u8)
//!      8    8  fleet id (first 8 bytes of SHA-256 of the fleet name)
//!     16    4  sender vehicle
//!     20    8  sender boot epoch (its link stage's start, Unix ns)
//!     28    8  frame sequence (per sender and epoch, +1 per frame)
//!     36    4  body length N
//!     40    N  body (below)
//!   40+N   32  HMAC-SHA256 under the fleet key over bytes 0 .. 40+N
//!
//! body: sensor u32 · scan sequence u64 · stamp (STAMP_LEN: ns i64 · error bound ns i64 ·
//!       master's share of the bound ns i64 · master reign u64) ·
//!       mount pose x y θ f64 · vehicle pose x y θ f64 · vehicle twist vx vy ω f64 ·
//!       pose covariance xx xy xθ yy yθ θθ f64 · localisation state u8 · pose source u8 ·
//!       angle_min angle_increment time_increment scan_time range_min range_max f32 ·
//!       beam count u16 · ranges · [intensities] · [flags]
//! ```
//!
//! Ranges travel as u16 millimetres when every range fits (0 … 65.533 m, or NaN/±∞): 0xFFFF is
//! NaN, 0xFFFE is +∞ (no return), 0xFFFD is −∞; a finite range is rounded to the millimetre
//! (the S300 reports whole centimetres). A scan with a range that does not fit (negative,
//! beyond 65.533 m) travels as f32, bit for bit. Nothing is ever clipped.

use swarm_schemas::{FixedVec, FleetStamp, LaserScan, Pose2, MAX_BEAMS};

/// Frame magic.
pub const MAGIC: [u8; 4] = *b"SWLK";
/// Wire version this build speaks.
pub const VERSION: u8 = 3;
/// Frame kind: one laser scan.
pub const KIND_SCAN: u8 = 1;
/// Frame kind: one object list (the sender's tracks, [`crate::objects`]).
pub const KIND_OBJECTS: u8 = 2;
/// Frame kind: the sender's collision warning ([`crate::warning`]), for fleet views.
pub const KIND_WARNING: u8 = 3;
/// Bytes before the body.
pub const HEADER_LEN: usize = 40;
/// Bytes of the authentication tag.
pub const TAG_LEN: usize = 32;
/// Fixed part of a scan body.
pub const SCAN_FIXED_LEN: usize = 4 + 8 + STAMP_LEN + 6 * 8 + MOTION_LEN + 6 * 4 + 2;
/// A [`FleetStamp`] on the wire: all four fields, so the receiver's merge gate can cancel the
/// master's share ([`FleetStamp::relative_bound_ns`]).
pub const STAMP_LEN: usize = 4 * 8;
/// Twist, covariance, state and source of the vehicle pose.
const MOTION_LEN: usize = 3 * 8 + 6 * 8 + 2;
/// The covariance's upper triangle, as indices into the row-major 3 × 3 matrix.
const UPPER: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
/// Largest frame this build sends or accepts (a full `MAX_BEAMS` scan with f32 ranges,
/// intensities and flags).
pub const MAX_FRAME: usize = HEADER_LEN + SCAN_FIXED_LEN + MAX_BEAMS * 9 + TAG_LEN;

const FLAG_F32_RANGES: u16 = 1;
const FLAG_INTENSITIES: u16 = 2;
const FLAG_BEAM_FLAGS: u16 = 4;
const MM_NAN: u16 = 0xFFFF;
const MM_POS_INF: u16 = 0xFFFE;
const MM_NEG_INF: u16 = 0xFFFD;
const MM_MAX_FINITE: f32 = 65.533;

/// Why a frame was dropped before its authentication could be checked, or why its body was
/// refused after it. Every reason has its own counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Shorter than a header and tag, or shorter than its body length says.
    Truncated,
    /// Longer than [`MAX_FRAME`] or than its body length says.
    Oversized,
    /// Not a link frame (magic).
    Garbage,
    /// A version or kind this build does not speak.
    WrongVersion,
    /// A body whose fields do not fit together (beam count, lengths).
    Malformed,
}

/// The header fields of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    /// Frame kind ([`KIND_SCAN`], [`KIND_OBJECTS`]).
    pub kind: u8,
    /// Body flags.
    pub flags: u16,
    /// Fleet id.
    pub fleet_id: [u8; 8],
    /// Sender vehicle.
    pub sender: u32,
    /// Sender boot epoch.
    pub epoch: u64,
    /// Frame sequence.
    pub sequence: u64,
    /// Body length.
    pub body_len: usize,
}

impl FrameHeader {
    /// Reads and checks the framing of `frame` (not its tag): returns the header.
    pub fn parse(frame: &[u8]) -> Result<Self, FrameError> {
        let n = frame.len().min(4);
        if frame[..n] != MAGIC[..n] {
            return Err(FrameError::Garbage);
        }
        if frame.len() > MAX_FRAME {
            return Err(FrameError::Oversized);
        }
        if frame.len() < HEADER_LEN + TAG_LEN {
            return Err(FrameError::Truncated);
        }
        if frame[4] != VERSION || !matches!(frame[5], KIND_SCAN | KIND_OBJECTS | KIND_WARNING) {
            return Err(FrameError::WrongVersion);
        }
        let mut r = Reader { buf: frame, at: 6 };
        let flags = r.u16();
        let fleet_id = r.bytes8();
        let sender = r.u32();
        let epoch = r.u64();
        let sequence = r.u64();
        let body_len = r.u32() as usize;
        let expected = HEADER_LEN + body_len + TAG_LEN;
        if frame.len() < expected {
            return Err(FrameError::Truncated);
        }
        if frame.len() > expected {
            return Err(FrameError::Oversized);
        }
        Ok(Self { kind: frame[5], flags, fleet_id, sender, epoch, sequence, body_len })
    }

    /// The bytes the tag covers.
    pub fn signed_part<'a>(&self, frame: &'a [u8]) -> &'a [u8] {
        &frame[..HEADER_LEN + self.body_len]
    }

    /// The tag.
    pub fn tag<'a>(&self, frame: &'a [u8]) -> &'a [u8] {
        &frame[HEADER_LEN + self.body_len..HEADER_LEN + self.body_len + TAG_LEN]
    }
}

/// Identity of a frame's sender, written into every frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sender {
    /// Fleet id.
    pub fleet_id: [u8; 8],
    /// Vehicle.
    pub vehicle: u32,
    /// Boot epoch.
    pub epoch: u64,
}

/// Writes the frame of `scan` with sequence `sequence` into `out` (cleared first), without the
/// tag: the caller appends it ([`crate::auth::FleetKey::sign_into`]). Returns the body length.
/// `out` must have capacity [`MAX_FRAME`] for this to allocate nothing.
pub fn encode_scan(sender: &Sender, sequence: u64, scan: &LaserScan, out: &mut Vec<u8>) -> usize {
    out.clear();
    let ranges = scan.ranges.as_slice();
    let f32_ranges = !ranges.iter().all(|&r| r.is_nan() || r.is_infinite() || (0.0..=MM_MAX_FINITE).contains(&r));
    let beams = ranges.len();
    let has_intensities = scan.intensities.len() == beams && beams > 0;
    let has_flags = scan.flags.len() == beams && beams > 0;
    let flags = (f32_ranges as u16) * FLAG_F32_RANGES
        | (has_intensities as u16) * FLAG_INTENSITIES
        | (has_flags as u16) * FLAG_BEAM_FLAGS;
    let body_len = SCAN_FIXED_LEN
        + beams * if f32_ranges { 4 } else { 2 }
        + if has_intensities { beams * 4 } else { 0 }
        + if has_flags { beams } else { 0 };
    write_header(out, KIND_SCAN, flags, sender, sequence, body_len);
    let h = &scan.header;
    out.extend_from_slice(&h.sensor_id.to_le_bytes());
    out.extend_from_slice(&h.sequence.to_le_bytes());
    put_stamp(out, &h.stamp);
    for p in [h.sensor_mount, h.vehicle_pose] {
        for v in [p.x, p.y, p.theta] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    for v in [h.vehicle_twist.vx, h.vehicle_twist.vy, h.vehicle_twist.omega] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for (i, j) in UPPER {
        out.extend_from_slice(&h.pose_covariance[3 * i + j].to_le_bytes());
    }
    out.extend_from_slice(&[h.localisation, h.pose_source]);
    for v in [scan.angle_min, scan.angle_increment, scan.time_increment, scan.scan_time, scan.range_min, scan.range_max] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(beams as u16).to_le_bytes());
    for &r in ranges {
        if f32_ranges {
            out.extend_from_slice(&r.to_le_bytes());
        } else {
            out.extend_from_slice(&range_to_mm(r).to_le_bytes());
        }
    }
    if has_intensities {
        for &v in scan.intensities.as_slice() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    if has_flags {
        out.extend_from_slice(scan.flags.as_slice());
    }
    debug_assert_eq!(out.len(), HEADER_LEN + body_len);
    body_len
}

/// Appends `stamp` ([`STAMP_LEN`] bytes).
pub(crate) fn put_stamp(out: &mut Vec<u8>, stamp: &FleetStamp) {
    out.extend_from_slice(&stamp.ns.to_le_bytes());
    out.extend_from_slice(&stamp.error_bound_ns.to_le_bytes());
    out.extend_from_slice(&stamp.master_bound_ns.to_le_bytes());
    out.extend_from_slice(&stamp.master_reign.to_le_bytes());
}

/// Writes a frame's header (`out` cleared before).
pub(crate) fn write_header(out: &mut Vec<u8>, kind: u8, flags: u16, sender: &Sender, sequence: u64, body_len: usize) {
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(kind);
    out.extend_from_slice(&flags.to_le_bytes());
    out.extend_from_slice(&sender.fleet_id);
    out.extend_from_slice(&sender.vehicle.to_le_bytes());
    out.extend_from_slice(&sender.epoch.to_le_bytes());
    out.extend_from_slice(&sequence.to_le_bytes());
    out.extend_from_slice(&(body_len as u32).to_le_bytes());
}

fn range_to_mm(r: f32) -> u16 {
    if r.is_nan() {
        MM_NAN
    } else if r == f32::INFINITY {
        MM_POS_INF
    } else if r == f32::NEG_INFINITY {
        MM_NEG_INF
    } else {
        (r * 1000.0).round() as u16
    }
}

fn mm_to_range(mm: u16) -> f32 {
    match mm {
        MM_NAN => f32::NAN,
        MM_POS_INF => f32::INFINITY,
        MM_NEG_INF => f32::NEG_INFINITY,
        _ => mm as f32 / 1000.0,
    }
}

/// The scan's fixed fields, read without touching the beams (to decide on a frame before
/// decoding it: stream, stamp, pose).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanSummary {
    /// Sensor.
    pub sensor: u32,
    /// Scan sequence.
    pub sequence: u64,
    /// Stamp.
    pub stamp: FleetStamp,
    /// Vehicle pose in the map frame.
    pub vehicle_pose: Pose2,
}

/// Reads the fixed part of the body of an authenticated frame.
pub fn scan_summary(header: &FrameHeader, frame: &[u8]) -> Result<ScanSummary, FrameError> {
    if header.kind != KIND_SCAN || header.body_len < SCAN_FIXED_LEN {
        return Err(FrameError::Malformed);
    }
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    let sensor = r.u32();
    let sequence = r.u64();
    let stamp = r.stamp();
    r.at += 24; // mount pose
    let vehicle_pose = Pose2::new(r.f64(), r.f64(), r.f64());
    r.at += MOTION_LEN + 24; // twist, covariance, state; angles and range limits
    check_body_layout(header, r.u16() as usize)?;
    Ok(ScanSummary { sensor, sequence, stamp, vehicle_pose })
}

/// The flags and the beam count must account for the body length exactly.
fn check_body_layout(header: &FrameHeader, beams: usize) -> Result<(), FrameError> {
    let f32_ranges = header.flags & FLAG_F32_RANGES != 0;
    let has_intensities = header.flags & FLAG_INTENSITIES != 0;
    let has_flags = header.flags & FLAG_BEAM_FLAGS != 0;
    if header.flags & !(FLAG_F32_RANGES | FLAG_INTENSITIES | FLAG_BEAM_FLAGS) != 0 || beams > MAX_BEAMS {
        return Err(FrameError::Malformed);
    }
    let expected = SCAN_FIXED_LEN
        + beams * if f32_ranges { 4 } else { 2 }
        + if has_intensities { beams * 4 } else { 0 }
        + if has_flags { beams } else { 0 };
    if expected != header.body_len {
        return Err(FrameError::Malformed);
    }
    Ok(())
}

/// Decodes the body of an authenticated frame into `scan` (every field written; the header's
/// vehicle is the frame's sender).
pub fn decode_scan(header: &FrameHeader, frame: &[u8], scan: &mut LaserScan) -> Result<(), FrameError> {
    if header.kind != KIND_SCAN || header.body_len < SCAN_FIXED_LEN {
        return Err(FrameError::Malformed);
    }
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    let h = &mut scan.header;
    h.vehicle_id = header.sender;
    h.sensor_id = r.u32();
    h.sequence = r.u64();
    h.stamp = r.stamp();
    h.sensor_mount = Pose2::new(r.f64(), r.f64(), r.f64());
    h.vehicle_pose = Pose2::new(r.f64(), r.f64(), r.f64());
    h.vehicle_twist = swarm_schemas::Twist2 { vx: r.f64(), vy: r.f64(), omega: r.f64() };
    for (i, j) in UPPER {
        let v = r.f64();
        h.pose_covariance[3 * i + j] = v;
        h.pose_covariance[3 * j + i] = v;
    }
    h.localisation = r.u8();
    h.pose_source = r.u8();
    h.reserved = [0; 6];
    scan.angle_min = r.f32();
    scan.angle_increment = r.f32();
    scan.time_increment = r.f32();
    scan.scan_time = r.f32();
    scan.range_min = r.f32();
    scan.range_max = r.f32();
    let beams = r.u16() as usize;
    check_body_layout(header, beams)?;
    let f32_ranges = header.flags & FLAG_F32_RANGES != 0;
    let has_intensities = header.flags & FLAG_INTENSITIES != 0;
    let has_flags = header.flags & FLAG_BEAM_FLAGS != 0;
    fill(&mut scan.ranges, beams, || if f32_ranges { r.f32() } else { mm_to_range(r.u16()) });
    if has_intensities {
        fill(&mut scan.intensities, beams, || r.f32());
    } else {
        scan.intensities.clear();
    }
    if has_flags {
        fill(&mut scan.flags, beams, || r.u8());
    } else {
        scan.flags.clear();
    }
    Ok(())
}

fn fill<T: Copy + Default>(v: &mut FixedVec<T, MAX_BEAMS>, n: usize, mut next: impl FnMut() -> T) {
    v.clear();
    for _ in 0..n {
        // Cannot fail: n ≤ MAX_BEAMS was checked.
        let _ = v.push(next());
    }
}

/// Bounds-checked little-endian reads; callers check lengths first, so a short read (which
/// would be a bug) yields zeros instead of a panic.
pub(crate) struct Reader<'a> {
    pub(crate) buf: &'a [u8],
    pub(crate) at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(s) = self.buf.get(self.at..self.at + N) {
            out.copy_from_slice(s);
        }
        self.at += N;
        out
    }
    pub(crate) fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    pub(crate) fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    pub(crate) fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    pub(crate) fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    pub(crate) fn i64(&mut self) -> i64 {
        i64::from_le_bytes(self.take())
    }
    pub(crate) fn stamp(&mut self) -> FleetStamp {
        FleetStamp { ns: self.i64(), error_bound_ns: self.i64(), master_bound_ns: self.i64(), master_reign: self.u64() }
    }
    pub(crate) fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    pub(crate) fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn bytes8(&mut self) -> [u8; 8] {
        self.take()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use swarm_schemas::FleetStamp;

    pub(crate) fn sample_scan(beams: usize) -> LaserScan {
        let mut s = LaserScan::default();
        s.header.vehicle_id = 3;
        s.header.sensor_id = 1;
        s.header.sequence = 77;
        s.header.stamp = FleetStamp {
            master_bound_ns: 180_000,
            master_reign: swarm_schemas::master_reign(4, 1_700_000_000),
            ..FleetStamp::new(1_700_000_000_123_456_789, 250_000)
        };
        s.header.sensor_mount = Pose2::new(0.3, -0.1, 0.5);
        s.header.vehicle_pose = Pose2::new(12.5, -3.25, 1.0);
        s.header.vehicle_twist = swarm_schemas::Twist2 { vx: 0.9, vy: -0.01, omega: 0.4 };
        s.header.pose_covariance = [4e-4, 1e-5, 2e-6, 1e-5, 9e-4, -3e-6, 2e-6, -3e-6, 1e-4];
        s.header.localisation = swarm_schemas::LocalisationState::Tracking as u8;
        s.header.pose_source = swarm_schemas::PoseSource::Localisation as u8;
        s.angle_min = -2.356;
        s.angle_increment = 0.00873;
        s.time_increment = 0.00007;
        s.scan_time = 0.04;
        s.range_min = 0.05;
        s.range_max = 30.0;
        for i in 0..beams {
            let r = match i % 50 {
                0 => f32::INFINITY,
                7 => f32::NAN,
                _ => 0.5 + (i as f32) * 0.01,
            };
            s.ranges.push(r).unwrap();
        }
        s
    }

    const SENDER: Sender = Sender { fleet_id: *b"fleet-id", vehicle: 3, epoch: 42 };

    #[test]
    fn scan_round_trips_in_millimetres() {
        let scan = sample_scan(541);
        let mut buf = Vec::with_capacity(MAX_FRAME);
        let body = encode_scan(&SENDER, 9, &scan, &mut buf);
        assert_eq!(body, SCAN_FIXED_LEN + 541 * 2);
        buf.extend_from_slice(&[0; TAG_LEN]);
        let h = FrameHeader::parse(&buf).unwrap();
        assert_eq!((h.sender, h.epoch, h.sequence, h.fleet_id), (3, 42, 9, SENDER.fleet_id));
        let mut back = LaserScan::default();
        decode_scan(&h, &buf, &mut back).unwrap();
        assert_eq!(back.header, scan.header);
        assert_eq!(back.ranges.len(), 541);
        for (a, b) in back.ranges.as_slice().iter().zip(scan.ranges.as_slice()) {
            assert!((a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= 0.0005, "{a} vs {b}");
        }
        assert!(back.intensities.is_empty() && back.flags.is_empty());
        let sum = scan_summary(&h, &buf).unwrap();
        assert_eq!((sum.sensor, sum.sequence, sum.vehicle_pose), (1, 77, scan.header.vehicle_pose));
    }

    #[test]
    fn ranges_that_do_not_fit_travel_as_f32_with_intensities_and_flags() {
        let mut scan = sample_scan(100);
        scan.ranges.as_mut_slice()[3] = 80.123_45;
        scan.ranges.as_mut_slice()[4] = -1.0;
        for i in 0..100 {
            scan.intensities.push(i as f32 * 1.5).unwrap();
            scan.flags.push((i % 8) as u8).unwrap();
        }
        let mut buf = Vec::new();
        encode_scan(&SENDER, 1, &scan, &mut buf);
        buf.extend_from_slice(&[0; TAG_LEN]);
        let h = FrameHeader::parse(&buf).unwrap();
        let mut back = LaserScan::default();
        decode_scan(&h, &buf, &mut back).unwrap();
        let bits = |s: &LaserScan| s.ranges.as_slice().iter().map(|r| r.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&scan));
        assert_eq!(back.intensities.as_slice(), scan.intensities.as_slice());
        assert_eq!(back.flags.as_slice(), scan.flags.as_slice());
    }

    #[test]
    fn bad_framing_is_named() {
        let scan = sample_scan(10);
        let mut buf = Vec::new();
        encode_scan(&SENDER, 1, &scan, &mut buf);
        buf.extend_from_slice(&[0; TAG_LEN]);
        assert_eq!(FrameHeader::parse(&buf[..buf.len() - 1]), Err(FrameError::Truncated));
        assert_eq!(FrameHeader::parse(&buf[..20]), Err(FrameError::Truncated));
        let mut longer = buf.clone();
        longer.push(0);
        assert_eq!(FrameHeader::parse(&longer), Err(FrameError::Oversized));
        let mut huge = buf.clone();
        huge.resize(MAX_FRAME + 1, 0);
        assert_eq!(FrameHeader::parse(&huge), Err(FrameError::Oversized));
        assert_eq!(FrameHeader::parse(b"hello"), Err(FrameError::Garbage));
        assert_eq!(FrameHeader::parse(b"SW"), Err(FrameError::Truncated));
        let mut garbage = buf.clone();
        garbage[0] = b'X';
        assert_eq!(FrameHeader::parse(&garbage), Err(FrameError::Garbage));
        let mut version = buf.clone();
        version[4] = VERSION + 1;
        assert_eq!(FrameHeader::parse(&version), Err(FrameError::WrongVersion));
        // A beam count that disagrees with the body length.
        let mut beams = buf.clone();
        beams[HEADER_LEN + SCAN_FIXED_LEN - 2] = 11;
        let h = FrameHeader::parse(&beams).unwrap();
        assert_eq!(decode_scan(&h, &beams, &mut LaserScan::default()), Err(FrameError::Malformed));
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // A small deterministic fuzz: random lengths and bytes, plus mutations of a valid frame.
        let scan = sample_scan(541);
        let mut valid = Vec::new();
        encode_scan(&SENDER, 1, &scan, &mut valid);
        valid.extend_from_slice(&[0; TAG_LEN]);
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut out = LaserScan::default();
        for _ in 0..20_000 {
            let mut frame = valid.clone();
            for _ in 0..(next() % 4) {
                let i = (next() as usize) % frame.len();
                frame[i] = next() as u8;
            }
            frame.truncate((next() as usize) % (frame.len() + 1));
            if let Ok(h) = FrameHeader::parse(&frame) {
                let _ = scan_summary(&h, &frame);
                let _ = decode_scan(&h, &frame, &mut out);
            }
        }
    }
}
