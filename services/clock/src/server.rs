//! The server role's protocol logic: answer client-mode requests with our (fleet) time.

use crate::client::MAX_DATAGRAM;
use crate::packet::{to_ntp, Mode, Packet, PacketError, HEADER_LEN};

/// Counters of the server role.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServerCounters {
    /// Requests answered.
    pub replied: u64,
    /// Datagrams shorter than a header or larger than [`MAX_DATAGRAM`].
    pub truncated: u64,
    /// Bad version bits.
    pub malformed: u64,
    /// Not a client-mode request (e.g. a server reply or a broadcast).
    pub wrong_mode: u64,
}

impl ServerCounters {
    /// Every dropped datagram.
    pub fn dropped(&self) -> u64 {
        self.truncated + self.malformed + self.wrong_mode
    }
}

/// What the server says about itself in every reply.
#[derive(Debug, Clone, Copy)]
pub struct ServerIdentity {
    /// Leap indicator: 0, or 3 while this server has no fleet time to give.
    pub leap: u8,
    /// Stratum (1: the fleet master is the reference).
    pub stratum: u8,
    /// Reference id (ASCII for stratum 1).
    pub reference_id: [u8; 4],
    /// Root dispersion advertised (ns): the master's own error bound.
    pub root_dispersion_ns: i64,
    /// The reference timestamp (fleet ns): a fleet master's reign start; `None`: a second
    /// before each reply (the master is its own reference, "updated" continuously).
    pub reference_ns: Option<i64>,
}

impl Default for ServerIdentity {
    fn default() -> Self {
        Self { leap: 0, stratum: 1, reference_id: *b"SWRM", root_dispersion_ns: 10_000, reference_ns: None }
    }
}

/// Answers requests.
#[derive(Debug, Clone, Default)]
pub struct Server {
    /// Identity.
    pub identity: ServerIdentity,
    /// Counters.
    pub counters: ServerCounters,
}

impl Server {
    /// The reply to the datagram `data` (of `len` bytes) that arrived at fleet instant `t2`; `t3`
    /// gives the fleet instant of transmission, read as late as possible.
    pub fn reply(&mut self, data: &[u8], len: usize, t2: i64, t3: impl FnOnce() -> i64) -> Option<[u8; HEADER_LEN]> {
        if len > MAX_DATAGRAM || len > data.len() {
            self.counters.truncated += 1;
            return None;
        }
        let request = match Packet::decode(&data[..len]) {
            Ok(p) if p.mode == Mode::Client => p,
            Ok(_) | Err(PacketError::Mode(_)) => {
                self.counters.wrong_mode += 1;
                return None;
            }
            Err(PacketError::Truncated(_)) => {
                self.counters.truncated += 1;
                return None;
            }
            Err(PacketError::Version(_)) => {
                self.counters.malformed += 1;
                return None;
            }
        };
        let mut reply = Packet {
            leap: self.identity.leap,
            version: request.version,
            mode: Mode::Server,
            stratum: self.identity.stratum,
            poll: request.poll,
            precision: -20, // ~1 µs: kernel receive stamps
            root_delay_ns: 0,
            root_dispersion_ns: self.identity.root_dispersion_ns,
            reference_id: self.identity.reference_id,
            reference_ts: to_ntp(self.identity.reference_ns.unwrap_or(t2 - 1_000_000_000)),
            origin_ts: request.transmit_ts,
            receive_ts: to_ntp(t2),
            transmit_ts: 0,
        };
        reply.transmit_ts = to_ntp(t3());
        let mut out = [0u8; HEADER_LEN];
        reply.encode(&mut out);
        self.counters.replied += 1;
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::Client;

    #[test]
    fn a_client_accepts_our_replies_and_garbage_gets_none() {
        let mut server = Server::default();
        let mut client = Client::new(9, 1_000_000_000);
        let t1 = 1_765_000_000_000_000_000;
        let req = client.request(t1);
        let rep = server.reply(&req, 48, t1 + 1_000_000, || t1 + 1_050_000).unwrap();
        let e = client.on_datagram(&rep, 48, t1 + 2_050_000).unwrap();
        assert!((e.offset_ns()).abs() < 10 && (e.delay_ns() - 2_000_000).abs() < 10);
        assert!(server.reply(&rep, 48, 0, || 0).is_none()); // a reply is not a request
        assert!(server.reply(&req, 20, 0, || 0).is_none());
        let mut v7 = req;
        v7[0] = (7 << 3) | 3;
        assert!(server.reply(&v7, 48, 0, || 0).is_none());
        assert!(server.reply(&req, 5000, 0, || 0).is_none());
        assert_eq!(server.counters, ServerCounters { replied: 1, truncated: 2, malformed: 1, wrong_mode: 1 });
    }
}
