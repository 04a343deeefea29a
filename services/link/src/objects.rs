//! The body of an object-list frame (kind 2): the tracks a vehicle shares
//! (`swarm_track::share`), in the map frame. Framing, tag and replay window are the scans'
//! ([`crate::wire`]); the frame sequence is the sender's one counter.
//!
//! ```text
//! body: stamp (wire::STAMP_LEN) · sender pose x y θ f64 · object count u16 ·
//!       objects, each OBJECT_LEN (81) bytes:
//!         id u32 · flags u8 (bit 0 heading resolved, bit 1 loaded) ·
//!         x y θ vx vy ω f32 · covariance of [x y vx vy], upper triangle row by row, 10 × f32 ·
//!         heading σ f32 · existence f32 · age s f32
//! ```
//!
//! Values travel as f32: 8 µm at 100 m from the origin, far below a track's σ. A list of one
//! object is 211 bytes with framing and tag, each further one 81.

use swarm_schemas::{Header, Pose2, Track, TrackSet, MAX_TRACKS, NOT_SHARED, UNKNOWN_VEHICLE};

use crate::wire::{put_stamp, write_header, FrameError, FrameHeader, Reader, Sender, HEADER_LEN, KIND_OBJECTS, STAMP_LEN};

/// Fixed part of an object-list body.
pub const OBJECTS_FIXED_LEN: usize = STAMP_LEN + 3 * 8 + 2;
/// Bytes per object.
pub const OBJECT_LEN: usize = 4 + 1 + 6 * 4 + 10 * 4 + 3 * 4;
/// Upper triangle of the 4 × 4 covariance, as indices into its row-major form.
const UPPER: [usize; 10] = [0, 1, 2, 3, 5, 6, 7, 10, 11, 15];

const FLAG_RESOLVED: u8 = 1;
const FLAG_LOADED: u8 = 2;

/// Writes the frame of `tracks` (the sender's, stamped by `header`: its stamp and vehicle pose)
/// into `out` (cleared first), without the tag. Returns the body length. Allocates nothing when
/// `out` has capacity [`crate::wire::MAX_FRAME`].
pub fn encode_objects(sender: &Sender, sequence: u64, header: &Header, tracks: &[Track], out: &mut Vec<u8>) -> usize {
    out.clear();
    let tracks = &tracks[..tracks.len().min(MAX_TRACKS)];
    let body_len = OBJECTS_FIXED_LEN + tracks.len() * OBJECT_LEN;
    write_header(out, KIND_OBJECTS, 0, sender, sequence, body_len);
    put_stamp(out, &header.stamp);
    let p = header.vehicle_pose;
    for v in [p.x, p.y, p.theta] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(tracks.len() as u16).to_le_bytes());
    for t in tracks {
        out.extend_from_slice(&t.id.to_le_bytes());
        out.push(if t.heading_resolved != 0 { FLAG_RESOLVED } else { 0 } | if t.loaded != 0 { FLAG_LOADED } else { 0 });
        for v in [t.pose.x, t.pose.y, t.pose.theta, t.velocity_x, t.velocity_y, t.yaw_rate] {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
        for k in UPPER {
            out.extend_from_slice(&(t.covariance[k] as f32).to_le_bytes());
        }
        for v in [t.heading_sigma, t.existence, t.age_s] {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    debug_assert_eq!(out.len(), HEADER_LEN + body_len);
    body_len
}

/// An object list's fixed fields, read before decoding it (stamp, sender pose).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectsSummary {
    /// Stamp (ns).
    pub stamp_ns: i64,
    /// The sender's map pose.
    pub vehicle_pose: Pose2,
    /// Objects.
    pub count: usize,
}

/// Reads the fixed part of an authenticated object-list frame and checks its layout.
pub fn objects_summary(header: &FrameHeader, frame: &[u8]) -> Result<ObjectsSummary, FrameError> {
    if header.kind != KIND_OBJECTS || header.flags != 0 || header.body_len < OBJECTS_FIXED_LEN {
        return Err(FrameError::Malformed);
    }
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    let stamp_ns = r.stamp().ns;
    let vehicle_pose = Pose2::new(r.f64(), r.f64(), r.f64());
    let count = r.u16() as usize;
    if count > MAX_TRACKS || header.body_len != OBJECTS_FIXED_LEN + count * OBJECT_LEN {
        return Err(FrameError::Malformed);
    }
    Ok(ObjectsSummary { stamp_ns, vehicle_pose, count })
}

/// Decodes an authenticated object-list frame into `out`: its header carries the sender as
/// vehicle, the stamp and the sender's pose; every track is `known_from` nobody here yet.
pub fn decode_objects(header: &FrameHeader, frame: &[u8], out: &mut TrackSet) -> Result<(), FrameError> {
    let summary = objects_summary(header, frame)?;
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    out.header = Header::default();
    out.header.vehicle_id = header.sender;
    out.header.sequence = header.sequence;
    out.header.stamp = r.stamp();
    out.header.vehicle_pose = Pose2::new(r.f64(), r.f64(), r.f64());
    r.at += 2;
    out.tracks.clear();
    for _ in 0..summary.count {
        let id = r.u32();
        let flags = r.u8();
        let mut f = || r.f32() as f64;
        let pose = Pose2::new(f(), f(), f());
        let (velocity_x, velocity_y, yaw_rate) = (f(), f(), f());
        let mut covariance = [0.0; 16];
        for k in UPPER {
            let v = f();
            covariance[k] = v;
            covariance[4 * (k % 4) + k / 4] = v;
        }
        let (heading_sigma, existence, age_s) = (f(), f(), f());
        let _ = out.tracks.push(Track {
            id,
            heading_resolved: (flags & FLAG_RESOLVED != 0) as u8,
            loaded: (flags & FLAG_LOADED != 0) as u8,
            missed: 0,
            pose,
            velocity_x,
            velocity_y,
            yaw_rate,
            covariance,
            heading_sigma,
            existence,
            age_s,
            known_from: NOT_SHARED,
            // Not on the wire: the receiver knows its fleet members by their own reports.
            vehicle: UNKNOWN_VEHICLE,
        }); // count ≤ MAX_TRACKS was checked
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{MAX_FRAME, TAG_LEN};

    const SENDER: Sender = Sender { fleet_id: *b"fleet-id", vehicle: 3, epoch: 42 };

    pub(crate) fn sample_tracks(n: usize) -> Vec<Track> {
        (0..n)
            .map(|i| {
                let mut covariance = [0.0; 16];
                for (r, c, v) in
                    [(0, 0, 4e-4), (1, 1, 5e-4), (0, 1, 1e-5), (2, 2, 1e-3), (3, 3, 2e-3), (0, 2, 2e-4), (1, 3, 3e-4)]
                {
                    covariance[4 * r + c] = v;
                    covariance[4 * c + r] = v;
                }
                Track {
                    id: 10 + i as u32,
                    heading_resolved: (i % 2) as u8,
                    loaded: 1,
                    pose: Pose2::new(12.5 + i as f64, -3.25, 1.0),
                    velocity_x: 0.8,
                    velocity_y: -0.1,
                    yaw_rate: 0.05,
                    covariance,
                    heading_sigma: 0.02,
                    existence: 0.97,
                    age_s: 4.5,
                    known_from: NOT_SHARED,
                    vehicle: UNKNOWN_VEHICLE,
                    ..Default::default()
                }
            })
            .collect()
    }

    #[test]
    fn an_object_list_round_trips_to_f32_precision() {
        let tracks = sample_tracks(3);
        let mut header = Header::default();
        header.stamp.ns = 1_700_000_000_123_456_789;
        header.stamp.error_bound_ns = 250_000;
        header.vehicle_pose = Pose2::new(5.0, 6.0, 0.5);
        let mut frame = Vec::with_capacity(MAX_FRAME);
        let body = encode_objects(&SENDER, 9, &header, &tracks, &mut frame);
        assert_eq!(body, OBJECTS_FIXED_LEN + 3 * OBJECT_LEN);
        frame.extend_from_slice(&[0u8; TAG_LEN]);
        assert_eq!(HEADER_LEN + OBJECTS_FIXED_LEN + OBJECT_LEN + TAG_LEN, 211, "the documented size of one object");
        let h = FrameHeader::parse(&frame).unwrap();
        assert_eq!((h.kind, h.sender, h.sequence), (KIND_OBJECTS, 3, 9));
        let mut out = TrackSet::default();
        decode_objects(&h, &frame, &mut out).unwrap();
        assert_eq!((out.header.vehicle_id, out.header.stamp, out.header.vehicle_pose), (3, header.stamp, header.vehicle_pose));
        for (a, b) in out.tracks.as_slice().iter().zip(&tracks) {
            assert_eq!((a.id, a.heading_resolved, a.loaded), (b.id, b.heading_resolved, b.loaded));
            assert!((a.pose.x - b.pose.x).abs() < 1e-5 && (a.velocity_y - b.velocity_y).abs() < 1e-6);
            for k in 0..16 {
                assert!((a.covariance[k] - b.covariance[k]).abs() < 1e-9, "{k}");
            }
        }
        // Scans' and lists' decoders refuse each other's frames; a wrong count is malformed.
        let mut scan = swarm_schemas::LaserScan::default();
        assert_eq!(crate::wire::decode_scan(&h, &frame, &mut scan), Err(FrameError::Malformed));
        let mut wrong = frame.clone();
        wrong[HEADER_LEN + OBJECTS_FIXED_LEN - 2] = 4;
        let hw = FrameHeader::parse(&wrong).unwrap();
        assert_eq!(objects_summary(&hw, &wrong), Err(FrameError::Malformed));
    }
}
