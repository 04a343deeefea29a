//! Fleet time (seed §2.1): the pieces of the clock-sync service that need no network — NTPv4
//! packets ([`packet`], RFC 5905) and the estimators ([`filter`]) that turn request/reply
//! samples into an offset, a drift and an error bound for the vehicle clock. The service itself
//! (client/server over UDP, iceoryx2 publication, the runtime's `now()`) builds on these.
#![deny(missing_docs)]

pub mod client;
pub mod election;
pub mod filter;
pub mod fleet;
pub mod net;
pub mod packet;
pub mod server;
pub mod service;
pub mod soft_clock;

/// One request/reply exchange: the four NTP timestamps, in nanoseconds.
///
/// `t1` client transmit and `t4` client receive are read from the local clock; `t2` server
/// receive and `t3` server transmit from the server's (fleet) clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// Client transmit (local clock).
    pub t1: i64,
    /// Server receive (fleet clock).
    pub t2: i64,
    /// Server transmit (fleet clock).
    pub t3: i64,
    /// Client receive (local clock).
    pub t4: i64,
}

impl Exchange {
    /// θ = ((t2 − t1) + (t3 − t4)) / 2: fleet − local, exact when both directions take equally long.
    pub fn offset_ns(&self) -> i64 {
        ((self.t2 - self.t1) + (self.t3 - self.t4)) / 2
    }

    /// δ = (t4 − t1) − (t3 − t2): the round trip spent on the network.
    pub fn delay_ns(&self) -> i64 {
        (self.t4 - self.t1) - (self.t3 - self.t2)
    }

    /// Whatever the asymmetry, the true offset lies within θ ± δ/2.
    pub fn bound_ns(&self) -> i64 {
        self.delay_ns().max(0) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_delay_of_an_asymmetric_exchange() {
        // Local clock 100 ms behind fleet; 3 ms up, 1 ms down, 1 ms in the server.
        let offset = 100_000_000;
        let t1 = 0;
        let t2 = t1 + 3_000_000 + offset;
        let t3 = t2 + 1_000_000;
        let t4 = t3 - offset + 1_000_000;
        let e = Exchange { t1, t2, t3, t4 };
        assert_eq!(e.delay_ns(), 4_000_000);
        assert_eq!(e.offset_ns(), offset + 1_000_000); // half the asymmetry
        assert!((e.offset_ns() - offset).abs() <= e.bound_ns());
    }
}
