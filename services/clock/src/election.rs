//! Electing the fleet's time master, so that fleet time outlives any one vehicle.
//!
//! Every vehicle of the `fleet` role serves fleet time and polls every other configured server.
//! Each reply says who its sender is ([`Rank`], carried in the NTP reference id), whether it has
//! fleet time (leap indicator ≠ 3), whether it is a master (stratum 1) and its bound (root
//! dispersion). From what answered within the last `silent_after` every vehicle makes the same
//! [`choice`], as PTP's best master clock algorithm does from its announce messages:
//!
//! - A live master is followed, and never preempted: a vehicle that returns (from a reboot or a
//!   partition) follows the master it finds, so it rejoins without stepping the fleet.
//! - With no live master, the best-ranked vehicle that has fleet time (it followed, now holds
//!   over) becomes the master and goes on serving the fleet time it had: the fleet moves by at
//!   most the bound it had then. The others follow it.
//! - A vehicle without fleet time (just started, or rebooted with its clock anywhere) never
//!   serves its own clock while a server with fleet time answers. Only when none does (the
//!   fleet's cold start) does the best-ranked vehicle answering start fleet time from its clock.
//! - Two masters that meet (a partition healed): the one with the larger bound — a master that
//!   heard nobody lets its bound grow — follows the other; bounds within a factor of two are a
//!   tie, which the rank breaks. The order ([`Candidate::master_order`]) is total, so no two
//!   masters follow each other.
//!
//! Followers follow a master or a better-ranked vehicle, so who-follows-whom has no cycle.

/// A clock's standing in the election: lower wins — the configured priority first (PTP's
/// `priority1`), then the vehicle id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Rank {
    /// Configured priority (0 best; vehicles default to 128).
    pub priority: u8,
    /// Vehicle id (its low 16 bits).
    pub id: u16,
}

/// First byte of a fleet server's reference id.
const TAG: u8 = b'S';

impl Rank {
    /// Any NTP server that is not a fleet vehicle (e.g. a hall's fixed chrony server): it never
    /// follows a vehicle, so it ranks first.
    pub const INFRASTRUCTURE: Rank = Rank { priority: 0, id: 0 };

    /// The reference id that carries this rank in a fleet server's replies.
    pub fn reference_id(self) -> [u8; 4] {
        let [hi, lo] = self.id.to_be_bytes();
        [TAG, self.priority, hi, lo]
    }

    /// The rank a reply's reference id carries; a server that does not speak the fleet role
    /// ranks as [`Rank::INFRASTRUCTURE`].
    pub fn from_reference_id(reference_id: [u8; 4]) -> Rank {
        match reference_id {
            [TAG, priority, hi, lo] => Rank { priority, id: u16::from_be_bytes([hi, lo]) },
            _ => Rank::INFRASTRUCTURE,
        }
    }
}

/// What a configured server last said of itself (or what this vehicle is).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Candidate {
    /// Its rank.
    pub rank: Rank,
    /// It answered within the silence limit (always, for this vehicle itself).
    pub alive: bool,
    /// Its replies carry fleet time (leap indicator ≠ 3).
    pub has_time: bool,
    /// It serves as a master (stratum 1).
    pub master: bool,
    /// Its error bound (root dispersion, ns).
    pub bound_ns: i64,
}

impl Candidate {
    /// The order among masters: the bound's power of two first (a master alone for long has
    /// let its bound grow), then the rank. Lower is better.
    pub fn master_order(&self) -> (u32, Rank) {
        (63 - (self.bound_ns.max(1) as u64).leading_zeros(), self.rank)
    }
}

/// The outcome of [`choice`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// Serve this vehicle's fleet time as the fleet's.
    Master,
    /// Follow the server at this index.
    Follow(usize),
    /// No fleet time yet: a better-ranked vehicle answering will start it.
    Wait,
}

/// The choice of vehicle `own` among `servers`.
pub fn choice(own: Candidate, servers: &[Candidate]) -> Choice {
    let with_time = || servers.iter().enumerate().filter(|(_, c)| c.alive && c.has_time);
    let best_master = with_time().filter(|(_, c)| c.master).min_by_key(|(_, c)| c.master_order());
    let best_ranked = with_time().min_by_key(|(_, c)| c.rank);
    if own.master && own.has_time {
        return match best_master {
            Some((i, m)) if m.master_order() < own.master_order() => Choice::Follow(i),
            _ => Choice::Master,
        };
    }
    if let Some((i, _)) = best_master {
        return Choice::Follow(i);
    }
    match best_ranked {
        Some((i, c)) if c.rank < own.rank || !own.has_time => Choice::Follow(i),
        Some(_) => Choice::Master,
        None if own.has_time => Choice::Master,
        None => match servers.iter().filter(|c| c.alive).min_by_key(|c| c.rank) {
            Some(c) if c.rank < own.rank => Choice::Wait,
            _ => Choice::Master,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rank(id: u16) -> Rank {
        Rank { priority: 128, id }
    }

    /// Vehicle `id`: alive, has time, master, bound (µs).
    fn c(id: u16, alive: bool, has_time: bool, master: bool, bound_us: i64) -> Candidate {
        Candidate { rank: rank(id), alive, has_time, master, bound_ns: bound_us * 1000 }
    }

    fn without_time(id: u16) -> Candidate {
        c(id, true, false, false, 0)
    }

    #[test]
    fn ranks_travel_in_the_reference_id() {
        let r = Rank { priority: 7, id: 513 };
        assert_eq!(Rank::from_reference_id(r.reference_id()), r);
        assert_eq!(Rank::from_reference_id(*b"GPS "), Rank::INFRASTRUCTURE);
        assert!(Rank { priority: 0, id: 9 } < Rank { priority: 1, id: 0 } && rank(1) < rank(2));
    }

    #[test]
    fn cold_start_the_best_ranked_starts_fleet_time_and_the_others_wait_then_follow() {
        assert_eq!(choice(without_time(0), &[without_time(1), without_time(2)]), Choice::Master);
        assert_eq!(choice(without_time(1), &[without_time(0), without_time(2)]), Choice::Wait);
        assert_eq!(choice(without_time(2), &[c(0, true, true, true, 10), without_time(1)]), Choice::Follow(0));
        // Vehicle 0 absent at the start: 1 is the best answering.
        assert_eq!(choice(without_time(1), &[c(0, false, false, false, 0), without_time(2)]), Choice::Master);
    }

    #[test]
    fn the_master_lost_the_next_best_takes_over_and_the_rest_follow_it() {
        // Vehicle 0 silent; 1 and 2 hold fleet time as its followers.
        let (v1, v2) = (c(1, true, true, false, 80), c(2, true, true, false, 80));
        assert_eq!(choice(v1, &[c(0, false, true, true, 10), v2]), Choice::Master);
        assert_eq!(choice(v2, &[c(0, false, true, true, 10), v1]), Choice::Follow(1));
        // Once 1 says it is the master, 2 follows it as such.
        assert_eq!(choice(v2, &[c(0, false, true, true, 10), c(1, true, true, true, 300)]), Choice::Follow(1));
    }

    #[test]
    fn a_returning_vehicle_follows_the_live_master_whatever_its_rank() {
        let master_1 = c(1, true, true, true, 300);
        // Vehicle 0 rebooted: no time; then synchronised through 1: it stays a follower.
        assert_eq!(choice(without_time(0), &[master_1, c(2, true, true, false, 400)]), Choice::Follow(0));
        assert_eq!(choice(c(0, true, true, false, 400), &[master_1, c(2, true, true, false, 400)]), Choice::Follow(0));
        // An infrastructure server with time and no master: followed before any vehicle.
        let hall = Candidate { rank: Rank::INFRASTRUCTURE, alive: true, has_time: true, master: false, bound_ns: 50_000 };
        assert_eq!(choice(c(0, true, true, false, 80), &[c(1, true, true, false, 80), hall]), Choice::Follow(1));
    }

    #[test]
    fn of_two_masters_that_meet_the_one_with_the_larger_bound_yields() {
        // Vehicle 0 was cut off as the master for a minute (bound grown to 6 ms); the others
        // elected 1 (0.3 ms). 0 yields, though better ranked: only it moves.
        let (lone_0, master_1) = (c(0, true, true, true, 6_000), c(1, true, true, true, 300));
        assert_eq!(choice(lone_0, &[master_1]), Choice::Follow(0));
        assert_eq!(choice(master_1, &[lone_0]), Choice::Master);
        // Bounds within a factor of two: the rank decides.
        let (a, b) = (c(0, true, true, true, 400), c(1, true, true, true, 300));
        assert_eq!((choice(a, &[b]), choice(b, &[a])), (Choice::Master, Choice::Follow(0)));
    }

    #[test]
    fn who_follows_whom_never_closes_a_circle() {
        // Every state of three vehicles (alive, time, master, bound 10 µs or 5 ms), each choosing
        // from the others' true states: following edges form no cycle.
        let state = |v: u16, bits: u32| {
            let b = bits >> (4 * v);
            c(v, true, b & 1 == 1, b & 2 == 2 && b & 1 == 1, if b & 4 == 4 { 5_000 } else { 10 })
        };
        for bits in 0u32..(1 << 12) {
            let vehicles: Vec<Candidate> = (0..3).map(|v| state(v, bits)).collect();
            let follows: Vec<Option<usize>> = (0..3)
                .map(|own| {
                    let others: Vec<usize> = (0..3).filter(|&v| v != own).collect();
                    let servers: Vec<Candidate> = others.iter().map(|&v| vehicles[v]).collect();
                    match choice(vehicles[own], &servers) {
                        Choice::Follow(i) => Some(others[i]),
                        _ => None,
                    }
                })
                .collect();
            for start in 0..3 {
                let (mut at, mut hops) = (start, 0);
                while let Some(next) = follows[at] {
                    at = next;
                    hops += 1;
                    assert!(hops <= 3, "a cycle in {vehicles:?}: {follows:?}");
                }
            }
        }
    }
}
