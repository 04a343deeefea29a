//! Replay protection as in IPsec (RFC 4303 §3.4.3): per sender, the highest sequence seen in its
//! newest boot epoch and a bitmap of the 128 sequences below it. A frame is accepted once; a frame
//! of an older epoch, already seen, or older than the window is a replay. The window is updated
//! only for frames whose tag verified, so forged frames cannot move it.

/// Window width (sequences).
pub const WINDOW: u64 = 128;

/// The verdict on one authenticated frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// New: accepted. `gap` frames between the previous highest and this one are missing so far
    /// (negative: this frame filled an earlier gap).
    Fresh {
        /// Change of the lost-frame count.
        lost_delta: i64,
        /// True when this frame started a new boot epoch of the sender.
        new_epoch: bool,
    },
    /// Seen before, older than the window, or from an older boot epoch.
    Replayed,
}

/// The window of one sender.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayWindow {
    epoch: u64,
    highest: u64,
    seen: u128,
    started: bool,
}

impl ReplayWindow {
    /// Decides on frame `sequence` of boot epoch `epoch` and records it if fresh.
    pub fn check(&mut self, epoch: u64, sequence: u64) -> Verdict {
        if !self.started || epoch > self.epoch {
            let new_epoch = self.started;
            *self = Self { epoch, highest: sequence, seen: 1, started: true };
            return Verdict::Fresh { lost_delta: 0, new_epoch };
        }
        if epoch < self.epoch {
            return Verdict::Replayed;
        }
        if sequence > self.highest {
            let shift = sequence - self.highest;
            self.seen = if shift >= WINDOW { 1 } else { (self.seen << shift) | 1 };
            self.highest = sequence;
            return Verdict::Fresh { lost_delta: (shift - 1) as i64, new_epoch: false };
        }
        let back = self.highest - sequence;
        if back >= WINDOW || self.seen & (1u128 << back) != 0 {
            return Verdict::Replayed;
        }
        self.seen |= 1u128 << back;
        Verdict::Fresh { lost_delta: -1, new_epoch: false }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_frame_is_accepted_once_and_gaps_are_counted() {
        let mut w = ReplayWindow::default();
        assert_eq!(w.check(10, 1), Verdict::Fresh { lost_delta: 0, new_epoch: false });
        assert_eq!(w.check(10, 1), Verdict::Replayed);
        assert_eq!(w.check(10, 2), Verdict::Fresh { lost_delta: 0, new_epoch: false });
        assert_eq!(w.check(10, 5), Verdict::Fresh { lost_delta: 2, new_epoch: false });
        // A late frame fills one of the two holes, once.
        assert_eq!(w.check(10, 4), Verdict::Fresh { lost_delta: -1, new_epoch: false });
        assert_eq!(w.check(10, 4), Verdict::Replayed);
        assert_eq!(w.check(10, 2), Verdict::Replayed);
        // Far ahead: the window moves; what fell out of it is a replay.
        assert_eq!(w.check(10, 5 + WINDOW + 3), Verdict::Fresh { lost_delta: WINDOW as i64 + 2, new_epoch: false });
        assert_eq!(w.check(10, 5), Verdict::Replayed);
        assert_eq!(w.check(10, 5 + 3), Verdict::Replayed, "out of the window");
        assert_eq!(w.check(10, 5 + 4), Verdict::Fresh { lost_delta: -1, new_epoch: false });
        // An older boot epoch is a replay; a newer one restarts the window.
        assert_eq!(w.check(9, 1_000_000), Verdict::Replayed);
        assert_eq!(w.check(11, 1), Verdict::Fresh { lost_delta: 0, new_epoch: true });
        assert_eq!(w.check(10, 1_000_000), Verdict::Replayed);
        assert_eq!(w.check(11, 1), Verdict::Replayed);
    }
}
