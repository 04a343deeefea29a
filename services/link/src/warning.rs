//! The body of a collision-warning frame (kind 3): the sender's newest `CollisionWarning`, for
//! whoever watches the fleet (`swarm fleet-view`). Vehicles do not subscribe to it: a vehicle
//! acts on its own warning, judged from its own tracks. Framing, tag and replay window are the
//! scans' ([`crate::wire`]).
//!
//! ```text
//! body: stamp (wire::STAMP_LEN) · sender pose x y θ f64 · level u8 ·
//!       track id u32 · time to collision s · closest approach s · closest approach m ·
//!       protective field m · warning field m · ego speed m/s, f32 each · tracks judged u16
//! ```
//!
//! 87 bytes of body, 159 with framing and tag. Sent when the level or the track changes (at
//! once: a new protective warning does not wait), else once per `[link.share] refresh_s`.

use swarm_schemas::{CollisionWarning, Header, Pose2, WarningLevel};

use crate::wire::{put_stamp, write_header, FrameError, FrameHeader, Reader, Sender, HEADER_LEN, KIND_WARNING, STAMP_LEN};

/// Length of a warning body.
pub const WARNING_LEN: usize = STAMP_LEN + 3 * 8 + 1 + 4 + 6 * 4 + 2;

/// Writes the frame of `w` into `out` (cleared first), without the tag. Allocates nothing when
/// `out` has capacity [`crate::wire::MAX_FRAME`].
pub fn encode_warning(sender: &Sender, sequence: u64, w: &CollisionWarning, out: &mut Vec<u8>) {
    out.clear();
    write_header(out, KIND_WARNING, 0, sender, sequence, WARNING_LEN);
    put_stamp(out, &w.header.stamp);
    let p = w.header.vehicle_pose;
    for v in [p.x, p.y, p.theta] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.push(w.level);
    out.extend_from_slice(&w.track_id.to_le_bytes());
    for v in [
        w.time_to_collision_s,
        w.closest_approach_s,
        w.closest_approach_m,
        w.protective_length_m,
        w.warning_length_m,
        w.ego_speed,
    ] {
        out.extend_from_slice(&(v as f32).to_le_bytes());
    }
    out.extend_from_slice(&(w.tracks.min(u16::MAX as u32) as u16).to_le_bytes());
    debug_assert_eq!(out.len(), HEADER_LEN + WARNING_LEN);
}

/// Reads the fixed fields of an authenticated warning frame (stamp, sender pose) and checks
/// its layout and level.
pub fn warning_summary(header: &FrameHeader, frame: &[u8]) -> Result<(i64, Pose2), FrameError> {
    if header.kind != KIND_WARNING || header.flags != 0 || header.body_len != WARNING_LEN {
        return Err(FrameError::Malformed);
    }
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    let stamp_ns = r.stamp().ns;
    let pose = Pose2::new(r.f64(), r.f64(), r.f64());
    if WarningLevel::from_wire(r.u8()).is_none() {
        return Err(FrameError::Malformed);
    }
    Ok((stamp_ns, pose))
}

/// Decodes an authenticated warning frame into `out`; its header carries the sender as
/// vehicle, the stamp and the sender's pose.
pub fn decode_warning(header: &FrameHeader, frame: &[u8], out: &mut CollisionWarning) -> Result<(), FrameError> {
    warning_summary(header, frame)?;
    let mut r = Reader { buf: frame, at: HEADER_LEN };
    *out = CollisionWarning {
        header: Header { vehicle_id: header.sender, sequence: header.sequence, ..Default::default() },
        ..Default::default()
    };
    out.header.stamp = r.stamp();
    out.header.vehicle_pose = Pose2::new(r.f64(), r.f64(), r.f64());
    out.level = r.u8();
    out.track_id = r.u32();
    let mut f = || r.f32() as f64;
    (out.time_to_collision_s, out.closest_approach_s, out.closest_approach_m) = (f(), f(), f());
    (out.protective_length_m, out.warning_length_m, out.ego_speed) = (f(), f(), f());
    out.tracks = r.u16() as u32;
    Ok(())
}

/// When a vehicle's warning goes out: at a change of level or track, else every `refresh_ns`.
#[derive(Debug, Clone, Copy)]
pub struct WarningGeneration {
    refresh_ns: i64,
    last: Option<(i64, u8, u32)>,
}

impl WarningGeneration {
    /// Refreshed every `refresh_s` seconds while nothing changes.
    pub fn new(refresh_s: f64) -> Self {
        Self { refresh_ns: (refresh_s * 1e9) as i64, last: None }
    }

    /// Whether `w` is due; if so it counts as sent.
    pub fn due(&mut self, w: &CollisionWarning) -> bool {
        let now = w.header.stamp.ns;
        let due = match self.last {
            None => true,
            Some((at, level, track)) => level != w.level || track != w.track_id || now - at >= self.refresh_ns || now < at,
        };
        if due {
            self.last = Some((now, w.level, w.track_id));
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::FleetKey;

    fn sample() -> CollisionWarning {
        let mut w = CollisionWarning { level: WarningLevel::Warning as u8, track_id: 7, tracks: 3, ..Default::default() };
        w.header.stamp.ns = 1_765_000_000_123_456_789;
        w.header.stamp.error_bound_ns = 1_000_000;
        w.header.vehicle_pose = Pose2::new(12.5, -3.25, 1.0);
        (w.time_to_collision_s, w.closest_approach_s, w.closest_approach_m) = (2.5, 2.75, 0.0);
        (w.protective_length_m, w.warning_length_m, w.ego_speed) = (0.92, 2.42, 1.0);
        w
    }

    #[test]
    fn a_warning_round_trips_and_a_bad_level_is_malformed() {
        let sender = Sender { fleet_id: *b"fleet-id", vehicle: 3, epoch: 42 };
        let key = FleetKey::from_bytes(&[7u8; 32]).unwrap();
        let mut frame = Vec::new();
        encode_warning(&sender, 9, &sample(), &mut frame);
        key.sign_into(&mut frame);
        assert_eq!(frame.len(), 159);
        let header = FrameHeader::parse(&frame).unwrap();
        assert!(key.verify(&header, &frame));
        let mut back = CollisionWarning::default();
        decode_warning(&header, &frame, &mut back).unwrap();
        let w = sample();
        assert_eq!(
            (back.header.vehicle_id, back.header.stamp, back.header.vehicle_pose),
            (3, w.header.stamp, w.header.vehicle_pose)
        );
        assert_eq!((back.level, back.track_id, back.tracks), (w.level, w.track_id, w.tracks));
        assert_eq!((back.time_to_collision_s, back.warning_length_m, back.ego_speed), (2.5, 2.42f32 as f64, 1.0));
        // Level 9 does not exist.
        frame[HEADER_LEN + STAMP_LEN + 24] = 9; // after the stamp and the pose
        assert_eq!(decode_warning(&header, &frame, &mut back), Err(FrameError::Malformed));
    }

    #[test]
    fn a_warning_goes_out_when_it_changes_or_once_a_second() {
        let mut g = WarningGeneration::new(1.0);
        let mut w = sample();
        assert!(g.due(&w), "the first");
        w.header.stamp.ns += 40_000_000;
        assert!(!g.due(&w), "unchanged, 40 ms later");
        w.level = WarningLevel::Protective as u8;
        w.header.stamp.ns += 40_000_000;
        assert!(g.due(&w), "the level changed");
        w.header.stamp.ns += 999_000_000;
        assert!(!g.due(&w));
        w.header.stamp.ns += 2_000_000;
        assert!(g.due(&w), "a second passed");
    }
}
