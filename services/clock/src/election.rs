//! Electing the fleet's time master, so that fleet time outlives any one vehicle.
//!
//! Every vehicle of the `fleet` role serves fleet time and polls every other configured server.
//! Each reply says who its sender is ([`Rank`], carried in the NTP reference id) and whether it
//! has fleet time (leap indicator ≠ 3). From what answered within the last `alive` window every
//! vehicle makes the same [`choice`], as PTP's best master clock algorithm does from its
//! announce messages: the best-ranked server that has fleet time is followed, directly.
//!
//! - Ranks strictly decrease along who-follows-whom, so no two vehicles can follow each other.
//! - A vehicle that has fleet time (it follows, or holds over, or is the master) becomes the
//!   master when no better-ranked server with fleet time answers: it goes on serving the fleet
//!   time it had, so the fleet is not stepped by the failover (by at most the bound it had).
//! - A vehicle without fleet time (just started, or rebooted with its clock anywhere) never
//!   serves its own clock while any server with fleet time answers: it follows one first, and
//!   only once synchronised may it take over (preempt) as the better-ranked master, from the
//!   fleet time it learnt. Only when no server answering has fleet time (the fleet's cold start)
//!   does the best-ranked vehicle answering start fleet time from its own clock; the others wait.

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

/// What a configured server last said of itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Candidate {
    /// Its rank.
    pub rank: Rank,
    /// It answered within the alive window.
    pub alive: bool,
    /// Its replies carry fleet time (leap indicator ≠ 3).
    pub has_time: bool,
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

/// The choice of a vehicle of rank `own` (`own_has_time`: it holds fleet time now) among
/// `servers`.
pub fn choice(own: Rank, own_has_time: bool, servers: &[Candidate]) -> Choice {
    let alive = || servers.iter().enumerate().filter(|(_, c)| c.alive);
    let best_with_time = alive().filter(|(_, c)| c.has_time).min_by_key(|(_, c)| c.rank);
    match best_with_time {
        Some((i, c)) if c.rank < own || !own_has_time => Choice::Follow(i),
        Some(_) => Choice::Master,
        None if own_has_time => Choice::Master,
        None => match alive().min_by_key(|(_, c)| c.rank) {
            Some((_, c)) if c.rank < own => Choice::Wait,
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

    fn c(id: u16, alive: bool, has_time: bool) -> Candidate {
        Candidate { rank: rank(id), alive, has_time }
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
        // Vehicles 0, 1, 2, nobody has time yet: 0 starts it; 1 and 2 wait for it.
        assert_eq!(choice(rank(0), false, &[c(1, true, false), c(2, true, false)]), Choice::Master);
        assert_eq!(choice(rank(1), false, &[c(0, true, false), c(2, true, false)]), Choice::Wait);
        assert_eq!(choice(rank(2), false, &[c(0, true, true), c(1, true, false)]), Choice::Follow(0));
        // Vehicle 0 absent at start: 1 is the best answering.
        assert_eq!(choice(rank(1), false, &[c(0, false, false), c(2, true, false)]), Choice::Master);
    }

    #[test]
    fn the_master_lost_the_next_best_takes_over_and_the_rest_follow_it() {
        // Vehicle 0 silent; 1 and 2 hold fleet time (holdover).
        assert_eq!(choice(rank(1), true, &[c(0, false, true), c(2, true, true)]), Choice::Master);
        assert_eq!(choice(rank(2), true, &[c(0, false, true), c(1, true, true)]), Choice::Follow(1));
        // A lone vehicle cut off from everyone keeps its fleet time as master of itself.
        assert_eq!(choice(rank(2), true, &[c(0, false, true), c(1, false, true)]), Choice::Master);
    }

    #[test]
    fn a_rebooted_vehicle_follows_first_and_takes_over_only_with_fleet_time() {
        // Vehicle 0 back with no time, 1 is the master: 0 follows 1, however well it ranks.
        assert_eq!(choice(rank(0), false, &[c(1, true, true), c(2, true, true)]), Choice::Follow(0));
        // Synchronised, it preempts; 1 then follows it.
        assert_eq!(choice(rank(0), true, &[c(1, true, true), c(2, true, true)]), Choice::Master);
        assert_eq!(choice(rank(1), true, &[c(0, true, true), c(2, true, true)]), Choice::Follow(0));
        // An infrastructure server with time ranks first.
        let hall = Candidate { rank: Rank::INFRASTRUCTURE, alive: true, has_time: true };
        assert_eq!(choice(rank(0), true, &[c(1, true, true), hall]), Choice::Follow(1));
    }

    #[test]
    fn who_follows_whom_never_closes_a_circle() {
        // Every pattern of three vehicles' liveness and time, seen by each: a follower always
        // follows a better rank, so following edges cannot form a cycle.
        for pattern in 0u32..64 {
            for own in 0..3u16 {
                let servers: Vec<Candidate> = (0..3u16)
                    .filter(|&v| v != own)
                    .map(|v| c(v, pattern >> (2 * v) & 1 == 1, pattern >> (2 * v + 1) & 1 == 1))
                    .collect();
                for own_has_time in [false, true] {
                    if let Choice::Follow(i) = choice(rank(own), own_has_time, &servers) {
                        assert!(servers[i].alive && servers[i].has_time);
                        assert!(servers[i].rank < rank(own) || !own_has_time, "{pattern:b} {own}");
                    }
                }
            }
        }
    }
}
