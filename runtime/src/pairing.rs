//! Matching messages of two topics that belong to the same scan, without copying: received
//! samples stay borrowed in a small ring until their partner arrives or they age out.

use std::collections::VecDeque;

use crate::{Received, ZeroInit};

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

    /// Samples held.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}
