//! Matching messages of two topics that belong to the same scan, without copying: received
//! samples stay borrowed in a small ring until their partner arrives or they age out.

use std::collections::VecDeque;

use crate::{Received, RuntimeError, Subscriber, ZeroInit};

/// Identity of a scan: vehicle, sensor, sequence number.
pub type ScanKey = (u32, u32, u64);

/// Holds up to `capacity` received samples for matching by key.
pub struct Pairing<T: ZeroInit> {
    pending: VecDeque<Received<T>>,
    capacity: usize,
    key: fn(&T) -> ScanKey,
}

impl<T: ZeroInit> Pairing<T> {
    /// A ring of `capacity` samples keyed by `key`. Keep `capacity` below the subscriber's
    /// borrowed-sample limit.
    pub fn new(capacity: usize, key: fn(&T) -> ScanKey) -> Self {
        Self { pending: VecDeque::with_capacity(capacity + 1), capacity, key }
    }

    /// Keeps `sample`; returns true if the oldest one had to be dropped to make room.
    pub fn insert(&mut self, sample: Received<T>) -> bool {
        let evicted = self.pending.len() >= self.capacity;
        if evicted {
            self.pending.pop_front();
        }
        self.pending.push_back(sample);
        evicted
    }

    /// Takes the sample with `key`; older samples of the same vehicle and sensor can no longer
    /// be matched and are dropped (their count is returned with it).
    pub fn take(&mut self, key: ScanKey) -> (Option<Received<T>>, usize) {
        let mut dropped = 0;
        let mut found = None;
        let mut i = 0;
        while i < self.pending.len() {
            let k = (self.key)(&self.pending[i]);
            if k == key {
                found = self.pending.remove(i);
                continue;
            }
            if (k.0, k.1) == (key.0, key.1) && k.2 < key.2 {
                self.pending.remove(i);
                dropped += 1;
                continue;
            }
            i += 1;
        }
        (found, dropped)
    }

    /// Takes the sample with `key`, receiving from `input` only as far as needed to find it.
    ///
    /// A stage that drained its whole input queue into the ring before matching would, once it
    /// is a few scans behind (descheduled, the machine froze), evict samples whose partners are
    /// still queued. Received in order instead, the ring holds only the samples between two
    /// partners (other streams' scans), however far behind the stage is; the rest wait in the
    /// subscriber's queue. A stream's samples arrive in sequence order (one publisher each), so
    /// a later sample of the same stream ends the search: the one sought was lost upstream.
    /// Returns the sample, if found, and how many samples were dropped (older ones of the
    /// stream, evictions).
    pub fn take_from(&mut self, input: &Subscriber<T>, key: ScanKey) -> Result<(Option<Received<T>>, usize), RuntimeError> {
        let (found, mut dropped) = self.take(key);
        let same_stream = |k: ScanKey| (k.0, k.1) == (key.0, key.1);
        if found.is_some() || self.pending.iter().any(|s| same_stream((self.key)(s))) {
            return Ok((found, dropped)); // held ones left of this stream are all later
        }
        while let Some(sample) = input.receive()? {
            let k = (self.key)(&sample);
            if k == key {
                return Ok((Some(sample), dropped));
            }
            if same_stream(k) && k.2 < key.2 {
                dropped += 1; // its partner is gone
                continue;
            }
            dropped += self.insert(sample) as usize;
            if same_stream(k) {
                break;
            }
        }
        Ok((None, dropped))
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{cleanup_instance, key_of, Runtime};
    use swarm_schemas::LaserScan;

    /// Publishes scans of `(vehicle, sequence)` on `publisher` in this order.
    fn publish(publisher: &crate::Publisher<LaserScan>, scans: &[(u32, u64)]) {
        for &(vehicle, sequence) in scans {
            publisher
                .publish(|s| {
                    s.header.vehicle_id = vehicle;
                    s.header.sequence = sequence;
                    true
                })
                .unwrap();
        }
    }

    #[test]
    fn a_stage_far_behind_finds_every_partner_and_a_lost_one_stops_the_search() {
        let prefix = format!("pairtest{}_", std::process::id());
        {
            let runtime = Runtime::new(&prefix, "pairing-test").unwrap();
            let input = runtime.subscriber::<LaserScan>("t/points").unwrap();
            let publisher = runtime.publisher::<LaserScan>("t/points").unwrap();
            let mut ring = Pairing::new(3, |s: &LaserScan| key_of(&s.header));
            // Twelve scans of two streams queued: four times the ring's capacity.
            let queued: Vec<(u32, u64)> = (1..=6).flat_map(|q| [(0, q), (1, q)]).collect();
            publish(&publisher, &queued);
            for &(vehicle, sequence) in &queued {
                let (found, dropped) = ring.take_from(&input, (vehicle, 0, sequence)).unwrap();
                assert_eq!(found.map(|s| s.header.sequence), Some(sequence), "vehicle {vehicle}");
                assert_eq!(dropped, 0);
                assert!(ring.len() <= 1, "held {}", ring.len());
            }
            // Stream 0's sequence 8 was lost upstream: sought, the search stops at 9 (kept for
            // its own partner), and the older 7 is dropped.
            publish(&publisher, &[(0, 7), (1, 7), (0, 9), (1, 8)]);
            let (found, dropped) = ring.take_from(&input, (0, 0, 8)).unwrap();
            assert!(found.is_none());
            assert_eq!(dropped, 1, "sequence 7 of stream 0");
            assert_eq!(ring.len(), 2, "stream 1's 7 and stream 0's 9 held");
            assert_eq!(ring.take_from(&input, (1, 0, 7)).unwrap().0.map(|s| s.header.sequence), Some(7));
            assert_eq!(ring.take_from(&input, (0, 0, 9)).unwrap().0.map(|s| s.header.sequence), Some(9));
            assert_eq!(ring.take_from(&input, (1, 0, 8)).unwrap().0.map(|s| s.header.sequence), Some(8));
            assert!(ring.is_empty());
            assert!(input.receive().unwrap().is_none());
        }
        cleanup_instance(&prefix).unwrap();
    }
}
