//! Telling a hung stage from a stalled machine.
//!
//! A virtual machine can freeze as a whole (on this project's VMs, idle, for up to 1.7 s: the
//! hypervisor runs another guest). Every process stops, the supervisor too; when they resume, the
//! supervisor's timer has long expired, and it would find every stage silent for longer than the
//! heartbeat limit and kill them all — a restart of the whole pipeline for a pause none of them
//! caused. The supervisor sees such a pause as its own late wake-up: it waits with a deadline it
//! computed, and a wake-up more than [`LATE_WAKE`] past that deadline means it did not run
//! either. Silence is then counted anew from one heartbeat period before the limit: a stage
//! frozen with it gets one heartbeat period after the pause to show a beat; a stage that really
//! hangs is killed that much later.

use std::time::{Duration, Instant};

/// A wake-up this late past its deadline is a stall of the supervisor. A timer of a process at
/// normal priority fires within ~0.1 ms. The bar is low on purpose: a freeze that ends just
/// after a stage's deadline (a 0.5 s freeze, say) must be seen too (at 20 ms one such slipped
/// through and a stage was restarted), and a wake-up taken for a stall by mistake only delays
/// a kill by one heartbeat period.
pub const LATE_WAKE: Duration = Duration::from_millis(2);

/// However often the supervisor stalls, a stage silent this much longer than its limit is hung
/// (late wake-ups that never end cannot keep a hung stage alive).
pub const MAX_FORGIVEN: Duration = Duration::from_secs(5);

/// Where the supervisor counts silence from, and how often it stalled.
#[derive(Debug, Clone)]
pub struct SilenceClock {
    heartbeat_timeout: Duration,
    heartbeat_period: Duration,
    /// Silence before this instant does not count (the last stall's end, less the grace).
    counted_from: Option<Instant>,
    /// Late wake-ups seen.
    pub stalls: u64,
    /// The longest lateness seen.
    pub longest: Duration,
}

impl SilenceClock {
    /// For stages that beat every `heartbeat_period` and are hung after `heartbeat_timeout`.
    pub fn new(heartbeat_timeout: Duration, heartbeat_period: Duration) -> Self {
        Self { heartbeat_timeout, heartbeat_period, counted_from: None, stalls: 0, longest: Duration::ZERO }
    }

    /// The supervisor woke at `now` from a wait that was to end at `deadline` (or earlier, on a
    /// message). Returns the lateness when this was a stall.
    pub fn woke(&mut self, deadline: Instant, now: Instant) -> Option<Duration> {
        let late = now.saturating_duration_since(deadline);
        if late <= LATE_WAKE {
            return None;
        }
        self.stalls += 1;
        self.longest = self.longest.max(late);
        let grace = self.heartbeat_timeout.saturating_sub(self.heartbeat_period);
        self.counted_from = Some(now.checked_sub(grace).unwrap_or(now));
        Some(late)
    }

    /// How long a stage silent since `since` has been silent, as far as a hang goes.
    pub fn silent_for(&self, since: Instant, now: Instant) -> Duration {
        now.saturating_duration_since(self.counted(since))
    }

    /// Whether a stage silent since `since` is hung, with silence limit `limit`.
    pub fn hung(&self, since: Instant, limit: Duration, now: Instant) -> bool {
        self.silent_for(since, now) > limit || now.saturating_duration_since(since) > limit + MAX_FORGIVEN
    }

    /// When a stage silent since `since` is hung, with silence limit `limit` (the supervisor's
    /// next deadline for it).
    pub fn hung_at(&self, since: Instant, limit: Duration) -> Instant {
        (self.counted(since) + limit).min(since + limit + MAX_FORGIVEN)
    }

    fn counted(&self, since: Instant) -> Instant {
        self.counted_from.map_or(since, |c| c.max(since))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMEOUT: Duration = Duration::from_millis(600);
    const PERIOD: Duration = Duration::from_millis(200);

    #[test]
    fn a_stage_frozen_with_the_supervisor_gets_one_heartbeat_period_after_the_stall() {
        let t0 = Instant::now();
        let mut clock = SilenceClock::new(TIMEOUT, PERIOD);
        let last_beat = t0;
        // The supervisor meant to check at the stage's limit and woke 1.1 s later.
        let woke = t0 + TIMEOUT + Duration::from_millis(1100);
        assert_eq!(clock.woke(t0 + TIMEOUT, woke), Some(Duration::from_millis(1100)));
        assert!(clock.silent_for(last_beat, woke) <= TIMEOUT - PERIOD);
        assert_eq!(clock.hung_at(last_beat, TIMEOUT), woke + PERIOD);
        // Still silent one heartbeat period (and a little) after the stall: hung.
        assert!(clock.silent_for(last_beat, woke + PERIOD + Duration::from_millis(1)) > TIMEOUT);
        assert_eq!((clock.stalls, clock.longest), (1, Duration::from_millis(1100)));
    }

    #[test]
    fn an_on_time_wake_up_forgives_nothing() {
        let t0 = Instant::now();
        let mut clock = SilenceClock::new(TIMEOUT, PERIOD);
        let woke = t0 + TIMEOUT + Duration::from_millis(1);
        assert_eq!(clock.woke(t0 + TIMEOUT, woke), None);
        assert!(clock.silent_for(t0, woke) > TIMEOUT);
        // Woken early by a message: not late at all.
        assert_eq!(clock.woke(woke + Duration::from_secs(1), woke), None);
        // 1 ms late: timer noise.
        assert_eq!(clock.woke(woke - Duration::from_millis(1), woke), None);
        assert_eq!(clock.stalls, 0);
    }

    #[test]
    fn stalls_without_end_cannot_keep_a_hung_stage_alive() {
        let t0 = Instant::now();
        let mut clock = SilenceClock::new(TIMEOUT, PERIOD);
        let mut now = t0 + TIMEOUT;
        while now < t0 + TIMEOUT + MAX_FORGIVEN {
            clock.woke(now - Duration::from_millis(10), now);
            assert!(!clock.hung(t0, TIMEOUT, now));
            now += Duration::from_millis(150);
        }
        clock.woke(now - Duration::from_millis(10), now);
        assert!(clock.hung(t0, TIMEOUT, now));
    }

    #[test]
    fn a_beat_after_the_stall_counts_from_itself() {
        let t0 = Instant::now();
        let mut clock = SilenceClock::new(TIMEOUT, PERIOD);
        let woke = t0 + Duration::from_secs(2);
        clock.woke(t0 + TIMEOUT, woke);
        let beat = woke + Duration::from_millis(50);
        let later = beat + Duration::from_millis(700);
        assert_eq!(clock.silent_for(beat, later), Duration::from_millis(700));
    }
}
