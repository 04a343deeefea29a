//! The client role's protocol logic, free of sockets: build a request, check a reply, count
//! what is dropped, honour kiss-o'-death. `crate::service` drives it over UDP.

use crate::packet::{accept_reply, Mode, Packet, PacketError, ReplyError, HEADER_LEN};
use crate::Exchange;

/// Why a datagram that reached the client was not used. Each has a counter in
/// [`ClientCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Dropped {
    /// Shorter than a header.
    #[error("truncated datagram")]
    Truncated,
    /// Larger than any NTP packet we accept.
    #[error("oversized datagram")]
    Oversized,
    /// Bad version or mode bits.
    #[error("malformed packet")]
    Malformed,
    /// A client-mode (or other non-reply) packet sent to the client.
    #[error("wrong mode")]
    WrongMode,
    /// A second copy of a reply already used.
    #[error("replayed reply")]
    Replayed,
    /// Origin timestamp matches no outstanding request: stale or spoofed.
    #[error("reply to no outstanding request")]
    BogusOrigin,
    /// Kiss-o'-death.
    #[error("kiss-o'-death")]
    Kiss,
    /// The server is not synchronised itself.
    #[error("server unsynchronised")]
    ServerUnsynchronised,
    /// Impossible timestamps, or a round trip longer than the limit.
    #[error("absurd sample")]
    Absurd,
}

/// Counters of the client role.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClientCounters {
    /// Requests sent.
    pub sent: u64,
    /// Replies turned into samples.
    pub accepted: u64,
    /// Requests never answered before the next poll.
    pub lost: u64,
    /// [`Dropped::Truncated`] and [`Dropped::Oversized`].
    pub truncated: u64,
    /// [`Dropped::Malformed`].
    pub malformed: u64,
    /// [`Dropped::WrongMode`].
    pub wrong_mode: u64,
    /// [`Dropped::Replayed`].
    pub replayed: u64,
    /// [`Dropped::BogusOrigin`].
    pub bogus_origin: u64,
    /// [`Dropped::Kiss`].
    pub kiss: u64,
    /// [`Dropped::ServerUnsynchronised`] and [`Dropped::Absurd`].
    pub absurd: u64,
}

impl std::ops::AddAssign for ClientCounters {
    /// Sums the counters of several servers' clients.
    fn add_assign(&mut self, o: Self) {
        self.sent += o.sent;
        self.accepted += o.accepted;
        self.lost += o.lost;
        self.truncated += o.truncated;
        self.malformed += o.malformed;
        self.wrong_mode += o.wrong_mode;
        self.replayed += o.replayed;
        self.bogus_origin += o.bogus_origin;
        self.kiss += o.kiss;
        self.absurd += o.absurd;
    }
}

impl ClientCounters {
    /// Every dropped datagram.
    pub fn dropped(&self) -> u64 {
        self.truncated + self.malformed + self.wrong_mode + self.replayed + self.bogus_origin + self.kiss + self.absurd
    }
}

/// What a kiss-o'-death told the client to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KissAction {
    /// `RATE`: poll half as often.
    SlowDown,
    /// `DENY` / `RSTR`: stop polling this server.
    Stop,
    /// Any other code: ignored (RFC 5905 §7.4: unknown codes are for information).
    Ignore,
}

/// Largest datagram accepted: header + extension fields / MAC (RFC 7822 caps practical sizes).
pub const MAX_DATAGRAM: usize = 1024;

/// Client state between requests.
#[derive(Debug, Clone)]
pub struct Client {
    outstanding: Option<(u64, i64)>,
    last_used_origin: Option<u64>,
    nonce: u64,
    max_delay_ns: i64,
    /// Counters.
    pub counters: ClientCounters,
    /// Set by a `DENY`/`RSTR` kiss: the server does not want us.
    pub denied: bool,
    /// Poll interval multiplier, doubled by each `RATE` kiss (≤ 64).
    pub backoff: u32,
}

impl Client {
    /// A client whose nonces start from `seed`; round trips above `max_delay_ns` are absurd.
    pub fn new(seed: u64, max_delay_ns: i64) -> Self {
        Self {
            outstanding: None,
            last_used_origin: None,
            nonce: seed | 1,
            max_delay_ns,
            counters: ClientCounters::default(),
            denied: false,
            backoff: 1,
        }
    }

    /// Builds the next request, to be sent at local instant `t1_local`. The transmit field
    /// carries a random nonce, not our clock (as chrony does): a reply must echo it, which an
    /// off-path attacker cannot guess, and the request does not reveal the local time.
    pub fn request(&mut self, t1_local: i64) -> [u8; HEADER_LEN] {
        if self.outstanding.is_some() {
            self.counters.lost += 1;
        }
        // xorshift64*: different every request, unpredictable enough against blind spoofing.
        self.nonce ^= self.nonce << 13;
        self.nonce ^= self.nonce >> 7;
        self.nonce ^= self.nonce << 17;
        let nonce = self.nonce.wrapping_mul(0x2545_F491_4F6C_DD1D);
        let packet = Packet { transmit_ts: nonce, ..Packet::request(0) };
        let mut out = [0u8; HEADER_LEN];
        packet.encode(&mut out);
        self.outstanding = Some((nonce, t1_local));
        self.counters.sent += 1;
        out
    }

    /// Checks a datagram of `len` bytes (`data` holds what fit the buffer) received at local
    /// instant `t4_local` and turns it into an exchange; everything else is counted and dropped.
    pub fn on_datagram(&mut self, data: &[u8], len: usize, t4_local: i64) -> Result<Exchange, Dropped> {
        let r = self.check(data, len, t4_local);
        if let Err(d) = r {
            let c = &mut self.counters;
            match d {
                Dropped::Truncated | Dropped::Oversized => c.truncated += 1,
                Dropped::Malformed => c.malformed += 1,
                Dropped::WrongMode => c.wrong_mode += 1,
                Dropped::Replayed => c.replayed += 1,
                Dropped::BogusOrigin => c.bogus_origin += 1,
                Dropped::Kiss => c.kiss += 1,
                Dropped::ServerUnsynchronised | Dropped::Absurd => c.absurd += 1,
            }
        } else {
            self.counters.accepted += 1;
        }
        r
    }

    fn check(&mut self, data: &[u8], len: usize, t4_local: i64) -> Result<Exchange, Dropped> {
        if len > MAX_DATAGRAM || len > data.len() {
            return Err(Dropped::Oversized);
        }
        let packet = Packet::decode(&data[..len]).map_err(|e| match e {
            PacketError::Truncated(_) => Dropped::Truncated,
            PacketError::Version(_) => Dropped::Malformed,
            PacketError::Mode(_) => Dropped::WrongMode,
        })?;
        if packet.mode != Mode::Server {
            return Err(Dropped::WrongMode);
        }
        if self.last_used_origin == Some(packet.origin_ts) {
            return Err(Dropped::Replayed);
        }
        let Some((nonce, t1)) = self.outstanding else { return Err(Dropped::BogusOrigin) };
        match accept_reply(&packet, nonce, t1, t4_local) {
            Ok(e) if e.delay_ns() > self.max_delay_ns => {
                self.outstanding = None;
                Err(Dropped::Absurd)
            }
            Ok(e) => {
                self.outstanding = None;
                self.last_used_origin = Some(nonce);
                Ok(e)
            }
            Err(ReplyError::BogusOrigin) => Err(Dropped::BogusOrigin),
            Err(ReplyError::NotAReply) => Err(Dropped::WrongMode),
            Err(ReplyError::Kiss(code)) => {
                self.outstanding = None;
                match kiss_action(code) {
                    KissAction::SlowDown => self.backoff = (self.backoff * 2).min(64),
                    KissAction::Stop => self.denied = true,
                    KissAction::Ignore => {}
                }
                Err(Dropped::Kiss)
            }
            Err(ReplyError::Unsynchronised) => {
                self.outstanding = None;
                Err(Dropped::ServerUnsynchronised)
            }
            Err(ReplyError::Absurd) => {
                self.outstanding = None;
                Err(Dropped::Absurd)
            }
        }
    }
}

/// RFC 5905 §7.4 kiss codes.
pub fn kiss_action(code: [u8; 4]) -> KissAction {
    match &code {
        b"RATE" => KissAction::SlowDown,
        b"DENY" | b"RSTR" => KissAction::Stop,
        _ => KissAction::Ignore,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packet::to_ntp;

    fn reply_to(request: &[u8; HEADER_LEN], t2: i64, t3: i64) -> [u8; HEADER_LEN] {
        let req = Packet::decode(request).unwrap();
        let p = Packet {
            mode: Mode::Server,
            stratum: 2,
            origin_ts: req.transmit_ts,
            receive_ts: to_ntp(t2),
            transmit_ts: to_ntp(t3),
            ..req
        };
        let mut out = [0u8; HEADER_LEN];
        p.encode(&mut out);
        out
    }

    #[test]
    fn replies_are_used_once_and_garbage_is_counted() {
        let mut c = Client::new(42, 1_000_000_000);
        let t1 = 1_765_000_000_000_000_000;
        let req = c.request(t1);
        let rep = reply_to(&req, t1 + 2_000_000, t1 + 2_100_000);
        assert_eq!(c.on_datagram(&rep[..30], 30, t1 + 4_000_000), Err(Dropped::Truncated));
        let mut bad = rep;
        bad[0] = (1 << 3) | 4;
        assert_eq!(c.on_datagram(&bad, 48, t1 + 4_000_000), Err(Dropped::Malformed));
        assert_eq!(c.on_datagram(&req, 48, t1 + 4_000_000), Err(Dropped::WrongMode));
        assert_eq!(c.on_datagram(&rep, 2000, t1 + 4_000_000), Err(Dropped::Oversized));
        let e = c.on_datagram(&rep, 48, t1 + 4_000_000).unwrap();
        assert!((e.delay_ns() - 3_900_000).abs() < 10);
        assert_eq!(c.on_datagram(&rep, 48, t1 + 5_000_000), Err(Dropped::Replayed));
        // A reply to an older request, after a new one went out.
        let old = c.request(t1 + 50_000_000);
        let _new = c.request(t1 + 100_000_000);
        let stale = reply_to(&old, t1 + 52_000_000, t1 + 52_000_000);
        assert_eq!(c.on_datagram(&stale, 48, t1 + 104_000_000), Err(Dropped::BogusOrigin));
        let k = c.counters;
        assert_eq!(
            (k.sent, k.accepted, k.lost, k.truncated, k.malformed, k.wrong_mode, k.replayed, k.bogus_origin),
            (3, 1, 1, 2, 1, 1, 1, 1)
        );
        assert_eq!(k.dropped(), 6);
    }

    #[test]
    fn kiss_of_death_slows_down_or_stops() {
        let mut c = Client::new(1, 1_000_000_000);
        for (code, backoff, denied) in [(*b"RATE", 2, false), (*b"RATE", 4, false), (*b"XYZW", 4, false), (*b"DENY", 4, true)] {
            let req = c.request(0);
            let mut p = Packet::decode(&reply_to(&req, 1, 2)).unwrap();
            p.stratum = 0;
            p.reference_id = code;
            let mut out = [0u8; HEADER_LEN];
            p.encode(&mut out);
            assert_eq!(c.on_datagram(&out, 48, 3), Err(Dropped::Kiss));
            assert_eq!((c.backoff, c.denied), (backoff, denied));
        }
    }

    #[test]
    fn random_datagrams_never_panic_and_are_all_counted() {
        let mut c = Client::new(5, 1_000_000_000);
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut buf = [0u8; 200];
        for i in 0..20_000 {
            if i % 50 == 0 {
                let _ = c.request(i);
            }
            let len = (next() % 200) as usize;
            for b in &mut buf[..len] {
                *b = next() as u8;
            }
            assert!(c.on_datagram(&buf, len, i).is_err());
        }
        assert_eq!(c.counters.dropped(), 20_000);
    }

    #[test]
    fn absurd_round_trips_are_dropped() {
        let mut c = Client::new(3, 500_000_000);
        let req = c.request(0);
        let rep = reply_to(&req, 1_000, 2_000);
        assert_eq!(c.on_datagram(&rep, 48, 900_000_000), Err(Dropped::Absurd));
        assert_eq!(c.counters.absurd, 1);
    }
}
