//! NTPv4 packet header (RFC 5905 §7.3): 48 bytes, big-endian. Timestamps are 32-bit seconds
//! since 1900 and a 32-bit fraction; we convert them to and from Unix nanoseconds.

/// Seconds from 1900-01-01 (NTP era 0) to 1970-01-01.
pub const NTP_UNIX_OFFSET_S: i64 = 2_208_988_800;
/// Bytes of the header without extensions or MAC.
pub const HEADER_LEN: usize = 48;

/// Association mode (RFC 5905 Figure 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// 3: client request.
    Client,
    /// 4: server reply.
    Server,
}

/// A decoded header (the fields this service uses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet {
    /// Leap indicator (3 = clock not synchronised).
    pub leap: u8,
    /// Version (4).
    pub version: u8,
    /// Mode.
    pub mode: Mode,
    /// Stratum (0 = kiss-o'-death in a reply).
    pub stratum: u8,
    /// Poll exponent (log2 s).
    pub poll: i8,
    /// Precision exponent (log2 s).
    pub precision: i8,
    /// Root delay (ns).
    pub root_delay_ns: i64,
    /// Root dispersion (ns).
    pub root_dispersion_ns: i64,
    /// Reference id (a kiss code such as `RATE` in a kiss-o'-death).
    pub reference_id: [u8; 4],
    /// Reference timestamp (raw NTP 64-bit).
    pub reference_ts: u64,
    /// Origin timestamp (raw): in a reply, the request's transmit timestamp.
    pub origin_ts: u64,
    /// Receive timestamp (raw).
    pub receive_ts: u64,
    /// Transmit timestamp (raw).
    pub transmit_ts: u64,
}

/// Why a datagram is not an acceptable NTP packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// Shorter than 48 bytes.
    #[error("truncated: {0} bytes, a header has 48")]
    Truncated(usize),
    /// Not NTP version 4 (3 is accepted from servers, as RFC 5905 allows).
    #[error("unsupported version {0}")]
    Version(u8),
    /// Neither client nor server mode.
    #[error("unexpected mode {0}")]
    Mode(u8),
}

/// Unix nanoseconds → NTP 64-bit timestamp.
pub fn to_ntp(unix_ns: i64) -> u64 {
    let secs = unix_ns.div_euclid(1_000_000_000) + NTP_UNIX_OFFSET_S;
    let nanos = unix_ns.rem_euclid(1_000_000_000) as u64;
    ((secs as u64 & 0xFFFF_FFFF) << 32) | ((nanos << 32) / 1_000_000_000)
}

/// Seconds of one NTP era (the 32-bit seconds field wraps after 2³² s, ~136 years).
const ERA_S: i64 = 1 << 32;

/// NTP 64-bit timestamp → Unix nanoseconds, in era 0 (1900-01-01 … 2036-02-07).
pub fn from_ntp(ts: u64) -> i64 {
    let secs = (ts >> 32) as i64 - NTP_UNIX_OFFSET_S;
    let frac = ts & 0xFFFF_FFFF;
    secs * 1_000_000_000 + ((frac * 1_000_000_000 + (1 << 31)) >> 32) as i64
}

/// NTP 64-bit timestamp → Unix nanoseconds in whichever era puts it nearest `reference_unix_ns`
/// (RFC 5905 §6: a timestamp names an instant only within ±68 years of a clock that knows the
/// era). Replies are resolved against our own clock, so the field's wrap on 2036-02-07 is
/// crossed without a jump.
pub fn from_ntp_near(ts: u64, reference_unix_ns: i64) -> i64 {
    let era0 = from_ntp(ts);
    let era_ns = ERA_S * 1_000_000_000;
    // The era k minimising |era0 + k·era − reference|.
    let k = (reference_unix_ns - era0 + era_ns / 2).div_euclid(era_ns);
    era0.saturating_add(k.saturating_mul(era_ns))
}

// Root delay and dispersion bound an error: both ways they round up (the short format's unit
// is 15.3 µs, more than a master's 10 µs claim, which rounded down would vanish).
fn short_to_ns(v: u32) -> i64 {
    (v as u64 * 1_000_000_000).div_ceil(1 << 16) as i64
}

fn ns_to_short(ns: i64) -> u32 {
    ((ns.max(0) as u64).min(u64::MAX >> 16) << 16).div_ceil(1_000_000_000).min(u32::MAX as u64) as u32
}

impl Packet {
    /// A client request transmitted at `transmit_unix_ns`.
    pub fn request(transmit_unix_ns: i64) -> Self {
        Self {
            leap: 0,
            version: 4,
            mode: Mode::Client,
            stratum: 0,
            poll: 0,
            precision: -20,
            root_delay_ns: 0,
            root_dispersion_ns: 0,
            reference_id: [0; 4],
            reference_ts: 0,
            origin_ts: 0,
            receive_ts: 0,
            transmit_ts: to_ntp(transmit_unix_ns),
        }
    }

    /// Encodes the header into `out` (48 bytes).
    pub fn encode(&self, out: &mut [u8; HEADER_LEN]) {
        let mode = match self.mode {
            Mode::Client => 3,
            Mode::Server => 4,
        };
        out[0] = (self.leap << 6) | ((self.version & 7) << 3) | mode;
        out[1] = self.stratum;
        out[2] = self.poll as u8;
        out[3] = self.precision as u8;
        out[4..8].copy_from_slice(&ns_to_short(self.root_delay_ns).to_be_bytes());
        out[8..12].copy_from_slice(&ns_to_short(self.root_dispersion_ns).to_be_bytes());
        out[12..16].copy_from_slice(&self.reference_id);
        out[16..24].copy_from_slice(&self.reference_ts.to_be_bytes());
        out[24..32].copy_from_slice(&self.origin_ts.to_be_bytes());
        out[32..40].copy_from_slice(&self.receive_ts.to_be_bytes());
        out[40..48].copy_from_slice(&self.transmit_ts.to_be_bytes());
    }

    /// Decodes a datagram; extension fields and a MAC after the header are ignored.
    pub fn decode(data: &[u8]) -> Result<Self, PacketError> {
        if data.len() < HEADER_LEN {
            return Err(PacketError::Truncated(data.len()));
        }
        let version = (data[0] >> 3) & 7;
        if !(3..=4).contains(&version) {
            return Err(PacketError::Version(version));
        }
        let mode = match data[0] & 7 {
            3 => Mode::Client,
            4 => Mode::Server,
            m => return Err(PacketError::Mode(m)),
        };
        let u32_at = |i: usize| u32::from_be_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]]);
        let u64_at = |i: usize| u64::from_be_bytes(data[i..i + 8].try_into().expect("8 bytes"));
        Ok(Self {
            leap: data[0] >> 6,
            version,
            mode,
            stratum: data[1],
            poll: data[2] as i8,
            precision: data[3] as i8,
            root_delay_ns: short_to_ns(u32_at(4)),
            root_dispersion_ns: short_to_ns(u32_at(8)),
            reference_id: [data[12], data[13], data[14], data[15]],
            reference_ts: u64_at(16),
            origin_ts: u64_at(24),
            receive_ts: u64_at(32),
            transmit_ts: u64_at(40),
        })
    }

    /// A kiss-o'-death reply (stratum 0): the server asks us to back off (`RATE`) or stop
    /// (`DENY`, `RSTR`).
    pub fn kiss_code(&self) -> Option<[u8; 4]> {
        (self.mode == Mode::Server && self.stratum == 0).then_some(self.reference_id)
    }
}

/// Why a reply is not used as a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// Not a server-mode packet.
    #[error("not a server reply")]
    NotAReply,
    /// Its origin timestamp is not our request's transmit timestamp: stale, duplicated or spoofed.
    #[error("origin timestamp does not match the outstanding request")]
    BogusOrigin,
    /// Kiss-o'-death with this code.
    #[error("kiss-o'-death {0:?}")]
    Kiss([u8; 4]),
    /// The server says its clock is not synchronised.
    #[error("server not synchronised")]
    Unsynchronised,
    /// Timestamps that cannot be (negative delay, server transmit before receive).
    #[error("absurd timestamps")]
    Absurd,
}

/// Checks a reply against the request we sent (`request_transmit`, raw NTP) and turns it into an
/// [`Exchange`](crate::Exchange) with our receive time `t4_unix_ns`.
pub fn accept_reply(
    reply: &Packet,
    request_transmit: u64,
    t1_unix_ns: i64,
    t4_unix_ns: i64,
) -> Result<crate::Exchange, ReplyError> {
    if reply.mode != Mode::Server {
        return Err(ReplyError::NotAReply);
    }
    if reply.origin_ts != request_transmit {
        return Err(ReplyError::BogusOrigin);
    }
    if let Some(code) = reply.kiss_code() {
        return Err(ReplyError::Kiss(code));
    }
    if reply.leap == 3 {
        return Err(ReplyError::Unsynchronised);
    }
    let e = crate::Exchange {
        t1: t1_unix_ns,
        t2: from_ntp_near(reply.receive_ts, t4_unix_ns),
        t3: from_ntp_near(reply.transmit_ts, t4_unix_ns),
        t4: t4_unix_ns,
    };
    if e.t3 < e.t2 || e.delay_ns() < 0 || e.t4 < e.t1 {
        return Err(ReplyError::Absurd);
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_round_trip_to_a_nanosecond() {
        for ns in [0i64, 1_765_000_000_123_456_789, 1_000_000_000, 999_999_999] {
            assert!((from_ntp(to_ntp(ns)) - ns).abs() <= 1, "{ns}");
        }
        assert_eq!(to_ntp(0) >> 32, NTP_UNIX_OFFSET_S as u64);
    }

    #[test]
    fn timestamps_past_the_2036_wrap_resolve_to_the_era_of_our_clock() {
        // 2036-02-07 06:28:16 UTC: the seconds field wraps to 0.
        let wrap_unix_s = ERA_S - NTP_UNIX_OFFSET_S;
        for ns in [
            (wrap_unix_s - 1) * 1_000_000_000 + 999_999_999,
            wrap_unix_s * 1_000_000_000,
            (wrap_unix_s + 1) * 1_000_000_000 + 123_456_789,
            2_208_988_800_000_000_000 + 5, // 2040
            1_765_000_000_123_456_789,     // 2025
        ] {
            let ts = to_ntp(ns);
            for reference in [ns, ns - 3_600_000_000_000, ns + 30_000_000_000_000_000] {
                assert!((from_ntp_near(ts, reference) - ns).abs() <= 1, "{ns} near {reference}");
            }
        }
        // In era 1 the field is small: read in era 0 it would be 1900.
        let after = (wrap_unix_s + 10) * 1_000_000_000;
        assert!(from_ntp(to_ntp(after)) < 0);
    }

    #[test]
    fn encode_decode_and_reject_malformed() {
        let p = Packet { root_delay_ns: 1_500_000, ..Packet::request(1_765_000_000_000_000_000) };
        let mut buf = [0u8; HEADER_LEN];
        p.encode(&mut buf);
        assert_eq!(buf[0], 0x23); // LI 0, VN 4, mode 3
        let back = Packet::decode(&buf).unwrap();
        assert_eq!(back.transmit_ts, p.transmit_ts);
        assert!((back.root_delay_ns - 1_500_000).abs() < 20_000);
        // Bounds round up: a master's 10 µs (less than the format's 15.3 µs unit) still arrives.
        for ns in [1, 10_000, 15_258, 1_500_000, 3_620_001] {
            let mut b = [0u8; HEADER_LEN];
            Packet { root_dispersion_ns: ns, ..p }.encode(&mut b);
            let got = Packet::decode(&b).unwrap().root_dispersion_ns;
            assert!(got >= ns && got - ns < 31_000, "{ns} → {got}");
        }
        assert_eq!(Packet::decode(&buf[..47]), Err(PacketError::Truncated(47)));
        let mut v2 = buf;
        v2[0] = (2 << 3) | 3;
        assert_eq!(Packet::decode(&v2), Err(PacketError::Version(2)));
        let mut m = buf;
        m[0] = (4 << 3) | 5;
        assert_eq!(Packet::decode(&m), Err(PacketError::Mode(5)));
    }

    #[test]
    fn replies_are_checked_against_the_request() {
        let t1 = 1_765_000_000_000_000_000;
        let req = Packet::request(t1);
        let reply = Packet {
            mode: Mode::Server,
            stratum: 2,
            origin_ts: req.transmit_ts,
            receive_ts: to_ntp(t1 + 2_000_000),
            transmit_ts: to_ntp(t1 + 2_100_000),
            ..req
        };
        let e = accept_reply(&reply, req.transmit_ts, t1, t1 + 4_000_000).unwrap();
        assert!((e.delay_ns() - 3_900_000).abs() < 10);
        assert_eq!(
            accept_reply(&Packet { origin_ts: 1, ..reply }, req.transmit_ts, t1, t1 + 4_000_000),
            Err(ReplyError::BogusOrigin)
        );
        assert_eq!(
            accept_reply(&Packet { stratum: 0, reference_id: *b"RATE", ..reply }, req.transmit_ts, t1, t1 + 4_000_000),
            Err(ReplyError::Kiss(*b"RATE"))
        );
        assert_eq!(
            accept_reply(&Packet { leap: 3, ..reply }, req.transmit_ts, t1, t1 + 4_000_000),
            Err(ReplyError::Unsynchronised)
        );
        assert_eq!(
            accept_reply(&Packet { mode: Mode::Client, ..reply }, req.transmit_ts, t1, t1 + 4_000_000),
            Err(ReplyError::NotAReply)
        );
        assert_eq!(accept_reply(&reply, req.transmit_ts, t1, t1 + 1_000), Err(ReplyError::Absurd));
    }
}
