//! What happens to a frame that arrives from the network, before anything reaches shared memory:
//! framing → fleet → tag → sender identity → roster → body layout → replay window → freshness →
//! range. Each refusal is counted by reason; a frame that passes names the local stream it is
//! republished on. Pure: no network, no shared memory, no allocation per frame.

use swarm_schemas::metrics::LatencyHistogram;
use swarm_schemas::{LinkDrops, LinkPeerStats, LinkStatus, Pose2};

use crate::auth::Keyring;
use crate::objects::objects_summary;
use crate::replay::{ReplayWindow, Verdict};
use crate::warning::warning_summary;
use crate::wire::{scan_summary, FrameError, FrameHeader, KIND_OBJECTS, KIND_WARNING};

/// A frame that may be republished.
#[derive(Debug, Clone, Copy)]
pub struct Accepted {
    /// Its header (for decoding the body).
    pub header: FrameHeader,
    /// Index of the (vehicle, sensor) stream in the roster's stream order; for an object list
    /// or a warning (`header.kind` [`KIND_OBJECTS`], [`KIND_WARNING`]) the peer's index.
    pub stream: usize,
    /// Index of the peer in the roster.
    pub peer: usize,
    /// The scan's stamp (fleet ns).
    pub stamp_ns: i64,
}

struct PeerState {
    stats: LinkPeerStats,
    window: ReplayWindow,
    lost: i64,
    age: LatencyHistogram,
}

/// The receiving side's state: keys, roster, replay windows, counters.
pub struct Receiver {
    fleet_id: [u8; 8],
    keys: Keyring,
    own_vehicle: u32,
    peers: Vec<PeerState>,
    streams: Vec<(u32, u32)>,
    range_m: f64,
    max_age_ns: i64,
    /// Drops before a frame could be attributed to a peer.
    pub drops: LinkDrops,
}

impl Receiver {
    /// A receiver for vehicle `own_vehicle` of fleet `fleet_id`; `peers` is the roster
    /// (vehicles), `streams` its (vehicle, sensor) streams in the order they are republished.
    pub fn new(
        fleet_id: [u8; 8],
        keys: Keyring,
        own_vehicle: u32,
        peers: &[u32],
        streams: &[(u32, u32)],
        range_m: f64,
        max_age_ms: f64,
    ) -> Self {
        Self {
            fleet_id,
            keys,
            own_vehicle,
            peers: peers
                .iter()
                .map(|&v| PeerState {
                    stats: LinkPeerStats { vehicle_id: v, ..Default::default() },
                    window: ReplayWindow::default(),
                    lost: 0,
                    age: LatencyHistogram::default(),
                })
                .collect(),
            streams: streams.to_vec(),
            range_m,
            max_age_ns: (max_age_ms * 1e6) as i64,
            drops: LinkDrops::default(),
        }
    }

    /// The keys from now on (the key file changed).
    pub fn set_keys(&mut self, keys: Keyring) {
        self.keys = keys;
    }

    /// Decides on `frame`, which arrived under a key naming vehicle `key_vehicle` (None: the
    /// key named none), while this vehicle stands at `own_pose` (None: not known yet), at fleet
    /// time `now_ns`.
    pub fn accept(&mut self, key_vehicle: Option<u32>, frame: &[u8], own_pose: Option<Pose2>, now_ns: i64) -> Option<Accepted> {
        let header = match FrameHeader::parse(frame) {
            Ok(h) => h,
            Err(e) => {
                let d = &mut self.drops;
                match e {
                    FrameError::Truncated => d.truncated += 1,
                    FrameError::Oversized => d.oversized += 1,
                    FrameError::Garbage => d.garbage += 1,
                    FrameError::WrongVersion => d.wrong_version += 1,
                    FrameError::Malformed => d.garbage += 1, // not produced by parse
                }
                return None;
            }
        };
        if header.fleet_id != self.fleet_id {
            self.drops.wrong_fleet += 1;
            return None;
        }
        if !self.keys.verify(&header, frame, now_ns) {
            self.drops.bad_tag += 1;
            return None;
        }
        if header.sender == self.own_vehicle || key_vehicle != Some(header.sender) {
            self.drops.id_mismatch += 1;
            return None;
        }
        let Some(peer) = self.peers.iter().position(|p| p.stats.vehicle_id == header.sender) else {
            self.drops.unknown_peer += 1;
            return None;
        };
        let state = &mut self.peers[peer];
        state.stats.received += 1;
        state.stats.bytes += frame.len() as u64;
        // What every kind has: a stamp and the sender's pose; a scan names its stream too.
        let summary = if header.kind == KIND_OBJECTS {
            objects_summary(&header, frame).map(|o| (peer, o.stamp_ns, o.vehicle_pose))
        } else if header.kind == KIND_WARNING {
            warning_summary(&header, frame).map(|(stamp_ns, pose)| (peer, stamp_ns, pose))
        } else {
            scan_summary(&header, frame).and_then(|s| {
                let stream = self.streams.iter().position(|&st| st == (header.sender, s.sensor)).ok_or(FrameError::Malformed)?;
                Ok((stream, s.stamp.ns, s.vehicle_pose))
            })
        };
        let Ok((stream, stamp_ns, vehicle_pose)) = summary else {
            state.stats.malformed += 1;
            return None;
        };
        match state.window.check(header.epoch, header.sequence) {
            Verdict::Replayed => {
                state.stats.replayed += 1;
                return None;
            }
            Verdict::Fresh { lost_delta, new_epoch } => {
                state.lost = if new_epoch { state.lost } else { state.lost + lost_delta };
                state.stats.lost = state.lost.max(0) as u64;
                state.stats.epochs += (new_epoch || state.stats.epochs == 0) as u32;
            }
        }
        if (now_ns - stamp_ns).abs() > self.max_age_ns {
            state.stats.stale += 1;
            return None;
        }
        if let Some(own) = own_pose {
            let d = (vehicle_pose.x - own.x).hypot(vehicle_pose.y - own.y);
            if !(d <= self.range_m) {
                state.stats.out_of_range += 1;
                return None;
            }
        }
        Some(Accepted { header, stream, peer, stamp_ns })
    }

    /// Records that `accepted` was republished at fleet time `now_ns`.
    pub fn republished(&mut self, accepted: &Accepted, now_ns: i64) {
        let state = &mut self.peers[accepted.peer];
        state.stats.republished += 1;
        state.stats.last_seen_ns = now_ns;
        state.age.record((now_ns - accepted.stamp_ns).max(0) as u64);
    }

    /// Records that an accepted frame's body could not be decoded after all.
    pub fn malformed(&mut self, accepted: &Accepted) {
        self.peers[accepted.peer].stats.malformed += 1;
    }

    /// Writes the drops and per-peer rows into `out`.
    pub fn fill_status(&self, out: &mut LinkStatus) {
        out.drops = self.drops;
        out.peers.clear();
        for p in &self.peers {
            let mut row = p.stats;
            row.age_ns = [p.age.percentile_ns(50.0), p.age.percentile_ns(99.0), p.age.max_ns()];
            let _ = out.peers.push(row); // the roster is ≤ MAX_PEERS (validated)
        }
    }

    /// The per-peer rows.
    pub fn peer_stats(&self) -> impl Iterator<Item = &LinkPeerStats> {
        self.peers.iter().map(|p| &p.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::{fleet_id, FleetKey};
    use crate::wire::{encode_scan, Sender, HEADER_LEN};

    const NOW: i64 = 1_700_000_000_123_456_789;

    fn receiver() -> Receiver {
        let key = FleetKey::from_bytes(&[1u8; 32]).unwrap();
        Receiver::new(fleet_id("hall"), Keyring::single(key), 0, &[1, 3], &[(1, 0), (3, 1)], 15.0, 500.0)
    }

    fn frame(
        key: &[u8; 32],
        fleet: &str,
        vehicle: u32,
        epoch: u64,
        seq: u64,
        f: impl Fn(&mut swarm_schemas::LaserScan),
    ) -> Vec<u8> {
        let mut scan = crate::wire::tests::sample_scan(541);
        scan.header.vehicle_id = vehicle;
        scan.header.sensor_id = if vehicle == 3 { 1 } else { 0 };
        scan.header.stamp.ns = NOW - 2_000_000;
        scan.header.vehicle_pose = Pose2::new(5.0, 0.0, 0.0);
        f(&mut scan);
        let mut out = Vec::new();
        encode_scan(&Sender { fleet_id: fleet_id(fleet), vehicle, epoch }, seq, &scan, &mut out);
        FleetKey::from_bytes(key).unwrap().sign_into(&mut out);
        out
    }

    #[test]
    fn good_frames_pass_once_and_everything_else_is_counted_by_reason() {
        let mut r = receiver();
        let own = Some(Pose2::new(0.0, 0.0, 0.0));
        let k = [1u8; 32];
        let good = frame(&k, "hall", 1, 7, 1, |_| {});
        let a = r.accept(Some(1), &good, own, NOW).expect("accepted");
        assert_eq!((a.stream, a.peer, a.stamp_ns), (0, 0, NOW - 2_000_000));
        r.republished(&a, NOW);
        assert!(r.accept(Some(1), &good, own, NOW).is_none(), "replayed");
        assert!(r.accept(Some(3), &frame(&k, "hall", 3, 1, 1, |_| {}), own, NOW).is_some());
        // Forged (other key), bit-flipped, other fleet, wrong claimed id, own id, unknown peer.
        assert!(r.accept(Some(1), &frame(&[2u8; 32], "hall", 1, 7, 2, |_| {}), own, NOW).is_none());
        let mut flipped = frame(&k, "hall", 1, 7, 3, |_| {});
        flipped[HEADER_LEN + 100] ^= 0x10;
        assert!(r.accept(Some(1), &flipped, own, NOW).is_none());
        assert!(r.accept(Some(1), &frame(&k, "other-hall", 1, 7, 4, |_| {}), own, NOW).is_none());
        assert!(r.accept(Some(3), &frame(&k, "hall", 1, 7, 5, |_| {}), own, NOW).is_none(), "key names 3, frame 1");
        assert!(r.accept(Some(0), &frame(&k, "hall", 0, 7, 5, |_| {}), own, NOW).is_none(), "claims to be us");
        assert!(r.accept(Some(9), &frame(&k, "hall", 9, 7, 5, |_| {}), own, NOW).is_none(), "not in the roster");
        assert!(r.accept(Some(1), b"hello", own, NOW).is_none());
        assert!(r.accept(Some(1), &good[..good.len() - 3], own, NOW).is_none());
        let d = r.drops;
        assert_eq!((d.bad_tag, d.wrong_fleet, d.id_mismatch, d.unknown_peer, d.truncated, d.garbage), (2, 1, 2, 1, 1, 1));
        // Stale, future, out of range, unknown sensor: authenticated, counted on the peer.
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 10, |s| s.header.stamp.ns = NOW - 900_000_000), own, NOW).is_none());
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 11, |s| s.header.stamp.ns = NOW + 900_000_000), own, NOW).is_none());
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 12, |s| s.header.vehicle_pose.x = 40.0), own, NOW).is_none());
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 13, |s| s.header.sensor_id = 5), own, NOW).is_none());
        let p = *r.peer_stats().next().unwrap();
        assert_eq!((p.received, p.replayed, p.stale, p.out_of_range, p.malformed, p.republished), (6, 1, 2, 1, 1, 1));
        // Sequence 2..9 never came (8 lost); 1 and 10–12 passed the window, 13 did not reach it.
        assert_eq!(p.lost, 8);
        let mut status = LinkStatus::default();
        r.fill_status(&mut status);
        assert_eq!(status.peers.len(), 2);
        assert!(status.peers.as_slice()[0].age_ns[0] > 1_000_000);
    }

    #[test]
    fn object_lists_pass_the_same_checks_as_scans() {
        let mut r = receiver();
        let k = FleetKey::from_bytes(&[1u8; 32]).unwrap();
        let list = |seq: u64, stamp: i64| {
            let mut header = swarm_schemas::Header::default();
            header.stamp.ns = stamp;
            header.vehicle_pose = Pose2::new(3.0, 0.0, 0.0);
            let tracks = [swarm_schemas::Track { id: 5, existence: 0.95, ..Default::default() }];
            let mut out = Vec::new();
            crate::objects::encode_objects(
                &Sender { fleet_id: fleet_id("hall"), vehicle: 3, epoch: 1 },
                seq,
                &header,
                &tracks,
                &mut out,
            );
            k.sign_into(&mut out);
            out
        };
        let own = Some(Pose2::new(0.0, 0.0, 0.0));
        let a = r.accept(Some(3), &list(1, NOW - 1_000_000), own, NOW).expect("accepted");
        assert_eq!((a.header.kind, a.peer, a.stream), (KIND_OBJECTS, 1, 1));
        assert!(r.accept(Some(3), &list(1, NOW - 1_000_000), own, NOW).is_none(), "replayed");
        assert!(r.accept(Some(3), &list(2, NOW - 900_000_000), own, NOW).is_none(), "stale");
        let mut bad = list(3, NOW);
        bad[crate::wire::HEADER_LEN + 40] = 9; // the object count
        assert!(r.accept(Some(3), &bad, own, NOW).is_none(), "tag broken");
        let p = r.peer_stats().nth(1).copied().unwrap();
        assert_eq!((p.received, p.replayed, p.stale), (3, 1, 1));
        assert_eq!(r.drops.bad_tag, 1);
    }

    #[test]
    fn a_restarted_peer_is_accepted_again() {
        let mut r = receiver();
        let k = [1u8; 32];
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 100, |_| {}), None, NOW).is_some());
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 8, 1, |_| {}), None, NOW).is_some(), "new boot epoch");
        assert!(r.accept(Some(1), &frame(&k, "hall", 1, 7, 101, |_| {}), None, NOW).is_none(), "old epoch");
        assert_eq!(r.peer_stats().next().unwrap().epochs, 2);
    }
}
