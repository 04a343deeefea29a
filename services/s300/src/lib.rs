//! SICK S300 continuous data output over RS-422 (500 kBaud 8N1), as the open drivers implement it
//! (cob_sick_s300, neo_sick_s300, sicks300). No capture of a real telegram is public, so the
//! tests build telegrams with [`encode`] and check them with the parser.
//!
//! Layout (header fields big-endian, distance words and CRC little-endian):
//!
//! | offset | bytes | content |
//! |---|---|---|
//! | 0 | 4 | `00 00 00 00` reply header |
//! | 4 | 2 | `00 00` block number |
//! | 6 | 2 | size in 16-bit words from offset 4 through the CRC (protocol 1.02); 1.03 leaves out 5 words |
//! | 8 | 2 | `FF`, device address (`07`; `08` for a slave) |
//! | 10 | 2 | protocol version `01 02` or `01 03` |
//! | 12 | 2 | status: `00 00` normal, `01 00` lockout |
//! | 14 | 4 | scan number |
//! | 18 | 2 | telegram number |
//! | 20 | 2 | `BB BB` distances (`AA AA` I/O, `CC CC` reflectors) |
//! | 22 | 2 | `11 11` measurement field 1 |
//! | 24 | 2·n | distance words: bits 0–12 cm, 13 reflector, 14 warning field, 15 protective field |
//! | 24+2n | 2 | CRC-16/CCITT-FALSE over offsets 4 … 23+2n |
#![deny(missing_docs)]

use swarm_schemas::{beam_flags, LaserScan, MAX_BEAMS};

/// Bytes before the distance words.
pub const HEADER_LEN: usize = 24;
/// The largest telegram the parser accepts (a full [`MAX_BEAMS`] scan).
pub const MAX_TELEGRAM: usize = HEADER_LEN + 2 * MAX_BEAMS + 2;
/// Distance value meaning "no return".
pub const NO_RETURN_CM: u16 = 0x1FFF;

/// Scan period: the mirror turns once per 40 ms.
pub const SCAN_TIME_S: f64 = 0.04;

/// Host instant (ns) of a distance telegram's first beam, from the instant its last byte
/// arrived: back over its transmission (10 bits per byte at `baud`) and over the sweep from the
/// first to the last beam ((beams − 1) × 40 ms / 720; 30 ms for 541 beams). The scanner sends a
/// telegram once its sweep is done; its internal delay before sending is not published and is
/// taken as zero (it falls within the stamp's error bound only if it is small: see docs/fleet-time.md).
pub fn first_beam_host_ns(last_byte_ns: i64, telegram_bytes: usize, beams: usize, baud: u32) -> i64 {
    let wire_ns = telegram_bytes as f64 * 10.0e9 / baud as f64;
    let sweep_ns = beams.saturating_sub(1) as f64 * (SCAN_TIME_S / 720.0) * 1e9;
    last_byte_ns - (wire_ns + sweep_ns).round() as i64
}

/// CRC-16/CCITT-FALSE (polynomial 0x1021, init 0xFFFF, no reflection, no final XOR), which the
/// CRC catalogue names CRC-16/IBM-3740.
const CRC16: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);

/// The S300 telegram checksum over `data`.
pub fn crc16(data: &[u8]) -> u16 {
    CRC16.checksum(data)
}

/// One decoded distance telegram.
#[derive(Debug, Clone, Copy)]
pub struct Telegram {
    /// Protocol version (0x0102 or 0x0103).
    pub version: u16,
    /// Status word (0 normal, 0x0100 lockout).
    pub status: u16,
    /// Scan number.
    pub scan_number: u32,
    /// Telegram number.
    pub telegram_number: u16,
    /// Distance words.
    pub words: [u16; MAX_BEAMS],
    /// Number of valid words.
    pub beams: usize,
    /// Length of the telegram on the wire (bytes, header through CRC).
    pub bytes: usize,
}

impl Telegram {
    /// Writes the scan into `out`: 541 beams from −135° in 0.5° steps, ranges in m (+∞ for no
    /// return, 0 for a zero reading), reflector/field bits in `flags`.
    pub fn to_laser_scan(&self, out: &mut LaserScan) {
        out.angle_min = (-135f32).to_radians();
        out.angle_increment = (270f32 / (self.beams.max(2) - 1) as f32).to_radians();
        out.range_min = 0.01;
        out.range_max = 81.90;
        out.scan_time = SCAN_TIME_S as f32;
        out.time_increment = (SCAN_TIME_S / 720.0) as f32;
        out.ranges.clear();
        out.flags.clear();
        out.intensities.clear();
        for &w in &self.words[..self.beams] {
            let cm = w & 0x1FFF;
            let r = if cm == NO_RETURN_CM { f32::INFINITY } else { cm as f32 / 100.0 };
            let mut f = 0;
            if w & (1 << 13) != 0 {
                f |= beam_flags::REFLECTOR;
            }
            if w & (1 << 14) != 0 {
                f |= beam_flags::WARNING_FIELD;
            }
            if w & (1 << 15) != 0 {
                f |= beam_flags::PROTECTIVE_FIELD;
            }
            // Cannot overflow: beams ≤ MAX_BEAMS.
            let _ = out.ranges.push(r);
            let _ = out.flags.push(f);
        }
    }
}

/// Encodes a distance telegram (protocol 1.02, device 07) into `out`, returning its length.
pub fn encode(scan_number: u32, telegram_number: u16, words: &[u16], out: &mut [u8]) -> usize {
    let n = words.len().min(MAX_BEAMS);
    let total = HEADER_LEN + 2 * n + 2;
    let b = &mut out[..total];
    b[..6].fill(0);
    let size_words = ((total - 4) / 2) as u16;
    b[6..8].copy_from_slice(&size_words.to_be_bytes());
    b[8] = 0xFF;
    b[9] = 0x07;
    b[10..12].copy_from_slice(&0x0102u16.to_be_bytes());
    b[12..14].fill(0);
    b[14..18].copy_from_slice(&scan_number.to_be_bytes());
    b[18..20].copy_from_slice(&telegram_number.to_be_bytes());
    b[20..22].copy_from_slice(&[0xBB, 0xBB]);
    b[22..24].copy_from_slice(&[0x11, 0x11]);
    for (i, w) in words[..n].iter().enumerate() {
        b[HEADER_LEN + 2 * i..HEADER_LEN + 2 * i + 2].copy_from_slice(&w.to_le_bytes());
    }
    let crc = crc16(&b[4..total - 2]);
    b[total - 2..].copy_from_slice(&crc.to_le_bytes());
    total
}

/// Distance words of a scan (m → cm, +∞/NaN/out of range → no return, flags → bits 13–15).
pub fn words_of(scan: &LaserScan, out: &mut [u16; MAX_BEAMS]) -> usize {
    let n = scan.ranges.len().min(MAX_BEAMS);
    for (i, &r) in scan.ranges.iter().take(n).enumerate() {
        let cm = if r.is_finite() && r >= 0.0 {
            ((r * 100.0).round() as u32).min(NO_RETURN_CM as u32 - 1) as u16
        } else {
            NO_RETURN_CM
        };
        let f = scan.flags.get(i).copied().unwrap_or(0);
        let mut w = cm;
        if f & beam_flags::REFLECTOR != 0 {
            w |= 1 << 13;
        }
        if f & beam_flags::WARNING_FIELD != 0 {
            w |= 1 << 14;
        }
        if f & beam_flags::PROTECTIVE_FIELD != 0 {
            w |= 1 << 15;
        }
        out[i] = w;
    }
    n
}

/// Counters of a stream parser.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParserCounts {
    /// Distance telegrams decoded.
    pub telegrams: u64,
    /// Telegrams whose CRC did not match.
    pub bad_crc: u64,
    /// Headers with an impossible size, address or version.
    pub bad_header: u64,
    /// Bytes skipped while searching for a header.
    pub skipped_bytes: u64,
    /// Valid telegrams that carry no distances (I/O, reflectors).
    pub other_telegrams: u64,
}

/// Incremental parser of the byte stream: feed bytes as they arrive, take telegrams out.
/// Garbage, truncated and corrupt telegrams are skipped and counted; the parser resynchronises
/// on the next header.
pub struct StreamParser {
    buf: Box<[u8; 2 * MAX_TELEGRAM]>,
    len: usize,
    counts: ParserCounts,
}

impl Default for StreamParser {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamParser {
    /// An empty parser (its buffer is allocated once, here).
    pub fn new() -> Self {
        Self { buf: Box::new([0; 2 * MAX_TELEGRAM]), len: 0, counts: ParserCounts::default() }
    }

    /// Counters so far.
    pub fn counts(&self) -> ParserCounts {
        self.counts
    }

    /// Bytes held after the telegram [`StreamParser::next`] returned last: they arrived after
    /// its last byte (the S300 source dates each telegram of one read by them).
    pub fn buffered(&self) -> usize {
        self.len
    }

    /// Free space for the next read.
    pub fn spare(&mut self) -> &mut [u8] {
        &mut self.buf[self.len..]
    }

    /// Marks `n` bytes of [`StreamParser::spare`] as filled.
    pub fn filled(&mut self, n: usize) {
        self.len = (self.len + n).min(self.buf.len());
    }

    /// Copies `bytes` in (as much as fits; call [`StreamParser::next`] in between for more).
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        let n = bytes.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&bytes[..n]);
        self.len += n;
        n
    }

    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    /// The next complete distance telegram, or `None` until more bytes are needed.
    pub fn next(&mut self, out: &mut Telegram) -> Option<()> {
        loop {
            // Find the start pattern: six zero bytes (reply header + block number).
            let start = (0..self.len.saturating_sub(5)).find(|&i| self.buf[i..i + 6] == [0; 6]);
            let Some(start) = start else {
                // Keep the last 5 bytes: they may begin a header.
                let keep = self.len.min(5);
                self.counts.skipped_bytes += (self.len - keep) as u64;
                self.consume(self.len - keep);
                return None;
            };
            if start > 0 {
                self.counts.skipped_bytes += start as u64;
                self.consume(start);
            }
            if self.len < 12 {
                return None;
            }
            let b = &self.buf;
            let size_words = u16::from_be_bytes([b[6], b[7]]) as usize;
            let version = u16::from_be_bytes([b[10], b[11]]);
            let extra = match version {
                0x0102 => 0,
                0x0103 => 5,
                _ => usize::MAX,
            };
            let total = if extra == usize::MAX { 0 } else { 4 + 2 * (size_words + extra) };
            if b[8] != 0xFF
                || !(b[9] == 0x07 || b[9] == 0x08)
                || !(HEADER_LEN + 2..=MAX_TELEGRAM).contains(&total)
                || total % 2 != 0
            {
                // Not a header after all (zeros inside data, or a corrupt header): skip a byte.
                self.counts.bad_header += 1;
                self.counts.skipped_bytes += 1;
                self.consume(1);
                continue;
            }
            if self.len < total {
                return None; // wait for the rest
            }
            let crc = u16::from_le_bytes([b[total - 2], b[total - 1]]);
            if crc16(&b[4..total - 2]) != crc {
                self.counts.bad_crc += 1;
                self.counts.skipped_bytes += 1;
                self.consume(1); // resynchronise inside: the real header may start later
                continue;
            }
            let kind = [b[20], b[21]];
            if kind != [0xBB, 0xBB] {
                self.counts.other_telegrams += 1;
                self.consume(total);
                continue;
            }
            out.version = version;
            out.status = u16::from_be_bytes([b[12], b[13]]);
            out.scan_number = u32::from_be_bytes([b[14], b[15], b[16], b[17]]);
            out.telegram_number = u16::from_be_bytes([b[18], b[19]]);
            out.beams = (total - HEADER_LEN - 2) / 2;
            out.bytes = total;
            for i in 0..out.beams {
                out.words[i] = u16::from_le_bytes([b[HEADER_LEN + 2 * i], b[HEADER_LEN + 2 * i + 1]]);
            }
            self.counts.telegrams += 1;
            self.consume(total);
            return Some(());
        }
    }
}

impl Default for Telegram {
    fn default() -> Self {
        Self { version: 0, status: 0, scan_number: 0, telegram_number: 0, words: [0; MAX_BEAMS], beams: 0, bytes: 0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    fn telegram(scan: u32) -> Vec<u8> {
        let words: Vec<u16> = (0..541).map(|i| (100 + i) as u16 | if i == 7 { 1 << 13 } else { 0 }).collect();
        let mut buf = vec![0u8; MAX_TELEGRAM];
        let n = encode(scan, 1, &words, &mut buf);
        buf.truncate(n);
        buf
    }

    #[test]
    fn round_trip_541_beams() {
        let t = telegram(42);
        assert_eq!(t.len(), 1108);
        assert_eq!(&t[6..8], &[0x02, 0x28]); // 552 words, as in the notes
        let mut p = StreamParser::new();
        p.push(&t);
        let mut out = Telegram::default();
        assert!(p.next(&mut out).is_some());
        assert_eq!((out.scan_number, out.beams, out.words[0]), (42, 541, 100));
        let mut scan = LaserScan::default();
        out.to_laser_scan(&mut scan);
        assert_eq!(scan.ranges.len(), 541);
        assert!((scan.ranges[1] - 1.01).abs() < 1e-6);
        assert_eq!(scan.flags[7], beam_flags::REFLECTOR);
        assert!((scan.angle_increment - 0.5f32.to_radians()).abs() < 1e-7);
        assert!(p.next(&mut out).is_none());
    }

    #[test]
    fn garbage_corruption_and_truncation_are_skipped_and_counted() {
        let mut stream = vec![0xAAu8, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x13, 0x37]; // garbage with zeros
        stream.extend(telegram(1));
        let mut bad = telegram(2);
        bad[500] ^= 0x40; // corrupt a distance word
        stream.extend(&bad);
        stream.extend(&telegram(3)[..600]); // truncated: the next header follows mid-telegram
        stream.extend(telegram(4));
        let mut p = StreamParser::new();
        let mut out = Telegram::default();
        let mut seen = Vec::new();
        // Feed in awkward chunks.
        for chunk in stream.chunks(97) {
            let mut rest = chunk;
            while !rest.is_empty() {
                let n = p.push(rest);
                rest = &rest[n..];
                while p.next(&mut out).is_some() {
                    seen.push(out.scan_number);
                }
            }
        }
        assert_eq!(seen, vec![1, 4]);
        let c = p.counts();
        assert!(c.bad_crc >= 1, "{c:?}");
        assert!(c.skipped_bytes > 600, "{c:?}");
        assert_eq!(c.telegrams, 2);
    }

    #[test]
    fn a_telegram_is_dated_back_over_its_wire_time_and_its_sweep() {
        // 1108 bytes at 500 kBaud = 22.16 ms; 541 beams = 540 × 40/720 ms = 30 ms.
        assert_eq!(first_beam_host_ns(1_000_000_000, 1108, 541, 500_000), 1_000_000_000 - 22_160_000 - 30_000_000);
        assert_eq!(first_beam_host_ns(0, 0, 1, 500_000), 0);
        // Two telegrams taken out of one read: the first ended a whole telegram's wire time earlier.
        let mut stream = telegram(1);
        stream.extend(telegram(2));
        let mut p = StreamParser::new();
        p.push(&stream);
        let mut out = Telegram::default();
        p.next(&mut out).unwrap();
        assert_eq!((out.scan_number, out.bytes, p.buffered()), (1, 1108, 1108));
        p.next(&mut out).unwrap();
        assert_eq!((out.scan_number, p.buffered()), (2, 0));
    }

    #[test]
    fn words_of_a_scan() {
        let mut scan = LaserScan::default();
        scan.ranges.copy_from_slice(&[1.234, f32::INFINITY, f32::NAN, 100.0]).unwrap();
        let mut w = [0u16; MAX_BEAMS];
        assert_eq!(words_of(&scan, &mut w), 4);
        assert_eq!(&w[..4], &[123, NO_RETURN_CM, NO_RETURN_CM, NO_RETURN_CM - 1]);
    }
}
