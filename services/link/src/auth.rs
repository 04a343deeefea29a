//! Frame authentication: HMAC-SHA256 under a fleet key read from a file.
//!
//! Why HMAC and not an AEAD: the scans need integrity and origin, not secrecy, and an HMAC has no
//! nonce that a reboot could repeat (a repeated ChaCha20-Poly1305 nonce would reveal the key
//! stream). Replays are the replay window's job ([`crate::replay`]).
//!
//! A shared fleet key proves that a frame comes from *a* vehicle of the fleet, not from which one:
//! any key holder can claim any vehicle id. The link checks what can be checked — the id in the
//! frame, the key expression it came under and the receiver's own id must agree — and says so;
//! per-vehicle signatures (ed25519) would be the next step if vehicles must not trust each other.
//!
//! Rotation ([`Keyring`]): a key file may hold several keys, each in force from a fleet time of
//! its own. Every vehicle signs with the key in force and also accepts, for `key_overlap_s`
//! either side of a change, the key before or after it; the link stage reads the file again
//! when it changes. So a new key is rolled out by appending `FROM HEX` to every vehicle's file
//! before FROM, and the fleet switches at FROM together, without stopping.

use std::path::Path;

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};

use crate::wire::{FrameHeader, TAG_LEN};

type HmacSha256 = Hmac<Sha256>;

/// The fleet's shared key, keyed once.
#[derive(Clone)]
pub struct FleetKey {
    keyed: HmacSha256,
}

impl std::fmt::Debug for FleetKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FleetKey(…)")
    }
}

/// What is wrong with a key file.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// Unreadable.
    #[error("fleet key {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Others than the owner may read it.
    #[error("fleet key {0}: readable by group or others (chmod 600)")]
    Permissions(String),
    /// Not 32–64 bytes of hex.
    #[error("fleet key {0}: expected 64 to 128 hex digits (32–64 bytes), e.g. from `openssl rand -hex 32`")]
    Format(String),
    /// A line of a key ring is not `HEX` or `FROM HEX`, or the starts do not rise.
    #[error("fleet key {path} line {line}: {why}")]
    Ring {
        /// The file.
        path: String,
        /// The line (1-based).
        line: usize,
        /// What is wrong.
        why: &'static str,
    },
}

impl FleetKey {
    /// A key from its bytes (at least 32).
    pub fn from_bytes(key: &[u8]) -> Option<Self> {
        if key.len() < 32 {
            return None;
        }
        HmacSha256::new_from_slice(key).ok().map(|keyed| Self { keyed })
    }

    /// Reads a key file of one key: 64–128 hex digits (whitespace ignored), mode 0600 or
    /// stricter. (A file of several, with their starts, is a [`Keyring`].)
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let name = path.display().to_string();
        let text = read_private(path)?;
        let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
        Self::from_hex(&digits).ok_or(KeyError::Format(name))
    }

    /// A key from 64–128 hex digits.
    fn from_hex(digits: &[u8]) -> Option<Self> {
        if digits.len() % 2 != 0 || !(64..=128).contains(&digits.len()) {
            return None;
        }
        let hex = |c: u8| (c as char).to_digit(16);
        let key: Option<Vec<u8>> = digits.chunks(2).map(|p| Some((hex(p[0])? * 16 + hex(p[1])?) as u8)).collect();
        Self::from_bytes(&key?)
    }

    /// Appends the tag of `out` (the frame so far) to `out`.
    pub fn sign_into(&self, out: &mut Vec<u8>) {
        let mut mac = self.keyed.clone();
        mac.update(out);
        let tag = mac.finalize().into_bytes();
        out.extend_from_slice(&tag[..TAG_LEN]);
    }

    /// True when the frame's tag is right (constant-time comparison).
    pub fn verify(&self, header: &FrameHeader, frame: &[u8]) -> bool {
        let mut mac = self.keyed.clone();
        mac.update(header.signed_part(frame));
        mac.verify_slice(header.tag(frame)).is_ok()
    }
}

/// A key file's text, if only its owner may read it.
fn read_private(path: &Path) -> Result<String, KeyError> {
    use std::os::unix::fs::PermissionsExt;
    let name = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|source| KeyError::Io { path: name.clone(), source })?;
    if meta.permissions().mode() & 0o077 != 0 {
        return Err(KeyError::Permissions(name));
    }
    std::fs::read_to_string(path).map_err(|source| KeyError::Io { path: name, source })
}

/// The fleet's keys over time. Key file format, one key a line (`#` comments, blank lines
/// ignored): `HEX` (in force from the beginning; only the first line may omit its start) or
/// `FROM HEX`, FROM in Unix seconds of fleet time (`date -d 2027-01-01T00:00Z +%s`), rising.
#[derive(Debug, Clone)]
pub struct Keyring {
    /// (in force from, fleet ns; the key), by start.
    keys: Vec<(i64, FleetKey)>,
    overlap_ns: i64,
}

impl Keyring {
    /// One key, in force from the beginning.
    pub fn single(key: FleetKey) -> Self {
        Self { keys: vec![(i64::MIN, key)], overlap_ns: 0 }
    }

    /// Keys from their starts (fleet ns), rising; `overlap_s` either side of each change.
    pub fn new(keys: Vec<(i64, FleetKey)>, overlap_s: f64) -> Option<Self> {
        (!keys.is_empty() && keys.windows(2).all(|w| w[0].0 < w[1].0))
            .then_some(Self { keys, overlap_ns: (overlap_s * 1e9) as i64 })
    }

    /// Reads a key file (mode 0600 or stricter).
    pub fn from_file(path: &Path, overlap_s: f64) -> Result<Self, KeyError> {
        let name = path.display().to_string();
        let text = read_private(path)?;
        let ring = |line, why| KeyError::Ring { path: name.clone(), line, why };
        let mut keys: Vec<(i64, FleetKey)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let (from, hex) = match line.split_once(char::is_whitespace) {
                Some((from, hex)) => {
                    let from: i64 = from.parse().map_err(|_| ring(i + 1, "expected HEX or FROM HEX, FROM in Unix seconds"))?;
                    (from.checked_mul(1_000_000_000).ok_or(ring(i + 1, "FROM out of range"))?, hex.trim())
                }
                None if keys.is_empty() => (i64::MIN, line),
                None => return Err(ring(i + 1, "only the first key may omit its start (FROM HEX)")),
            };
            let key = FleetKey::from_hex(hex.as_bytes()).ok_or(ring(i + 1, "expected 64 to 128 hex digits"))?;
            if keys.last().is_some_and(|&(before, _)| before >= from) {
                return Err(ring(i + 1, "starts must rise from line to line"));
            }
            keys.push((from, key));
        }
        Self::new(keys, overlap_s).ok_or(KeyError::Format(name))
    }

    /// Index of the key in force at `now_ns` (before the first start: the first key).
    fn in_force(&self, now_ns: i64) -> usize {
        self.keys.partition_point(|&(from, _)| from <= now_ns).saturating_sub(1)
    }

    /// The key to sign with at `now_ns`.
    pub fn signing(&self, now_ns: i64) -> &FleetKey {
        &self.keys[self.in_force(now_ns)].1
    }

    /// True when the frame's tag is right under the key in force at `now_ns`, or under the one
    /// before or after it within the overlap of their change.
    pub fn verify(&self, header: &FrameHeader, frame: &[u8], now_ns: i64) -> bool {
        let i = self.in_force(now_ns);
        let (from, key) = &self.keys[i];
        if key.verify(header, frame) {
            return true;
        }
        let previous = i > 0 && now_ns < from.saturating_add(self.overlap_ns);
        let next = self.keys.get(i + 1).filter(|(next_from, _)| now_ns >= next_from.saturating_sub(self.overlap_ns));
        (previous && self.keys[i - 1].1.verify(header, frame)) || next.is_some_and(|(_, k)| k.verify(header, frame))
    }

    /// Keys in the ring.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Never: a ring has a key.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

/// The fleet id of fleet `name`: the first 8 bytes of its SHA-256.
pub fn fleet_id(name: &str) -> [u8; 8] {
    let digest = Sha256::digest(name.as_bytes());
    let mut id = [0u8; 8];
    id.copy_from_slice(&digest[..8]);
    id
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{encode_scan, Sender};

    #[test]
    fn signed_frames_verify_and_every_flipped_bit_fails() {
        let key = FleetKey::from_bytes(&[7u8; 32]).unwrap();
        let other = FleetKey::from_bytes(&[8u8; 32]).unwrap();
        let sender = Sender { fleet_id: fleet_id("hall-a"), vehicle: 1, epoch: 5 };
        let scan = crate::wire::tests::sample_scan(60);
        let mut frame = Vec::new();
        encode_scan(&sender, 3, &scan, &mut frame);
        key.sign_into(&mut frame);
        let h = FrameHeader::parse(&frame).unwrap();
        assert!(key.verify(&h, &frame));
        assert!(!other.verify(&h, &frame));
        for bit in 0..frame.len() * 8 {
            let mut flipped = frame.clone();
            flipped[bit / 8] ^= 1 << (bit % 8);
            if let Ok(h) = FrameHeader::parse(&flipped) {
                assert!(!key.verify(&h, &flipped), "bit {bit} flipped and still verified");
            }
        }
    }

    #[test]
    fn a_ring_signs_with_the_key_in_force_and_accepts_its_neighbours_within_the_overlap() {
        let (old, new, newer) = ([1u8; 32], [2u8; 32], [3u8; 32]);
        let key = |b: &[u8; 32]| FleetKey::from_bytes(b).unwrap();
        let s = 1_000_000_000i64;
        let ring = Keyring::new(vec![(i64::MIN, key(&old)), (100 * s, key(&new)), (200 * s, key(&newer))], 10.0).unwrap();
        let sender = Sender { fleet_id: fleet_id("hall-a"), vehicle: 1, epoch: 5 };
        let signed = |k: &FleetKey| {
            let mut frame = Vec::new();
            encode_scan(&sender, 3, &crate::wire::tests::sample_scan(10), &mut frame);
            k.sign_into(&mut frame);
            frame
        };
        let accepts = |k: &[u8; 32], t: i64| {
            let f = signed(&key(k));
            ring.verify(&FrameHeader::parse(&f).unwrap(), &f, t)
        };
        let signs = |t: i64| {
            let f = signed(ring.signing(t));
            [&old, &new, &newer].iter().position(|k| key(k).verify(&FrameHeader::parse(&f).unwrap(), &f))
        };
        assert_eq!((signs(0), signs(100 * s - 1), signs(100 * s), signs(250 * s)), (Some(0), Some(0), Some(1), Some(2)));
        // Long before a change: only the key in force.
        assert!(accepts(&old, 50 * s) && !accepts(&new, 50 * s) && !accepts(&newer, 50 * s));
        // Within 10 s either side of the change at 100 s: both.
        for t in [90 * s, 99 * s, 100 * s, 109 * s] {
            assert!(accepts(&old, t) && accepts(&new, t), "at {t}");
        }
        assert!(!accepts(&old, 110 * s) && accepts(&new, 110 * s) && !accepts(&newer, 110 * s));
        assert!(!accepts(&old, 195 * s) && accepts(&newer, 195 * s));
        assert!(!accepts(&[9u8; 32], 100 * s), "a key outside the ring never");
        assert!(Keyring::new(vec![(5, key(&old)), (5, key(&new))], 1.0).is_none(), "starts must rise");
        let single = Keyring::single(key(&old));
        assert_eq!(single.len(), 1);
        assert!(!single.is_empty());
    }

    #[test]
    fn key_ring_files_are_read_and_bad_lines_named() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("swarm-link-ring-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fleet.key");
        let write = |text: &str| {
            std::fs::write(&path, text).unwrap();
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        };
        let (a, b) = ("ab".repeat(32), "cd".repeat(32));
        write(&format!("# the fleet's keys\n{a}\n\n1798761600 {b}  # from 2027-01-01\n"));
        let ring = Keyring::from_file(&path, 60.0).unwrap();
        assert_eq!(ring.len(), 2);
        write(&format!("{a}\n"));
        assert_eq!(Keyring::from_file(&path, 60.0).unwrap().len(), 1, "a one-key file is a ring of one");
        for (text, line, why) in [
            (format!("{a}\n{b}\n"), 2, "only the first"),
            (format!("x {a}\n"), 1, "Unix seconds"),
            (format!("5 {a}\n4 {b}\n"), 2, "rise"),
            (format!("{a}\n7 abcd\n"), 2, "hex digits"),
        ] {
            write(&text);
            let e = Keyring::from_file(&path, 60.0).unwrap_err().to_string();
            assert!(e.contains(&format!("line {line}")) && e.contains(why), "{text:?}: {e}");
        }
        write("");
        assert!(matches!(Keyring::from_file(&path, 60.0), Err(KeyError::Format(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn key_files_are_checked() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("swarm-link-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fleet.key");
        std::fs::write(&path, format!("{}\n", "ab".repeat(32))).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(FleetKey::from_file(&path), Err(KeyError::Permissions(_))));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(FleetKey::from_file(&path).is_ok());
        std::fs::write(&path, "abcd").unwrap();
        assert!(matches!(FleetKey::from_file(&path), Err(KeyError::Format(_))));
        std::fs::write(&path, "zz".repeat(32)).unwrap();
        assert!(matches!(FleetKey::from_file(&path), Err(KeyError::Format(_))));
        assert!(matches!(FleetKey::from_file(&dir.join("missing")), Err(KeyError::Io { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
        assert_ne!(fleet_id("a"), fleet_id("b"));
    }
}
