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
}

impl FleetKey {
    /// A key from its bytes (at least 32).
    pub fn from_bytes(key: &[u8]) -> Option<Self> {
        if key.len() < 32 {
            return None;
        }
        HmacSha256::new_from_slice(key).ok().map(|keyed| Self { keyed })
    }

    /// Reads a key file: 64–128 hex digits (whitespace ignored), mode 0600 or stricter.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let name = path.display().to_string();
        let meta = std::fs::metadata(path).map_err(|source| KeyError::Io { path: name.clone(), source })?;
        if meta.permissions().mode() & 0o077 != 0 {
            return Err(KeyError::Permissions(name));
        }
        let text = std::fs::read_to_string(path).map_err(|source| KeyError::Io { path: name.clone(), source })?;
        let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
        if digits.len() % 2 != 0 || !(64..=128).contains(&digits.len()) {
            return Err(KeyError::Format(name));
        }
        let mut key = Vec::with_capacity(digits.len() / 2);
        for pair in digits.chunks(2) {
            let hex = |c: u8| (c as char).to_digit(16);
            match (hex(pair[0]), hex(pair[1])) {
                (Some(h), Some(l)) => key.push((h * 16 + l) as u8),
                _ => return Err(KeyError::Format(name)),
            }
        }
        Self::from_bytes(&key).ok_or(KeyError::Format(name))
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
