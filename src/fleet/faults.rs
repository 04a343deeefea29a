//! Faults injected into a running simulated fleet (`swarm fleet --faults SPEC`), and what each
//! did, as the other vehicles' status files show it.

use std::time::{Duration, Instant};

use crate::supervisor::StatusReport;

/// One fault of a `--faults` list: `vehicle` is the vehicle hit, `at` the start (s after the
/// fleet's start), `down` / `span` its duration (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// `kill:vN@T[+D]`: the whole vehicle killed (SIGKILL to its supervisor; its stages die with
    /// it), and with `+D` started again D seconds later.
    Kill {
        /// The vehicle.
        vehicle: u32,
        /// Start (s).
        at: f64,
        /// Down for (s); none: for good.
        down: Option<f64>,
    },
    /// `kill-master@T[+D]`: the vehicle serving fleet time then, killed (and started again).
    KillMaster {
        /// Start (s).
        at: f64,
        /// Down for (s); none: for good.
        down: Option<f64>,
    },
    /// `link-down:vN@T+D`: the vehicle's network interface down for D seconds (namespaces only).
    LinkDown {
        /// The vehicle.
        vehicle: u32,
        /// Start (s).
        at: f64,
        /// How long (s).
        down: f64,
    },
    /// `flap:vN@T+D`: its interface down and up every half second for D seconds.
    Flap {
        /// The vehicle.
        vehicle: u32,
        /// Start (s).
        at: f64,
        /// How long (s).
        span: f64,
    },
    /// `router-kill[:rN]@T[+D]`: router N (default 0) killed, and with `+D` started again.
    RouterKill {
        /// The router.
        router: u32,
        /// Start (s).
        at: f64,
        /// Down for (s); none: for good.
        down: Option<f64>,
    },
    /// `reboot:vN@T`: killed, and started again [`REBOOT_PAUSE`] later (a new process: a new
    /// boot epoch on the link, its clock service starting without fleet time).
    Reboot {
        /// The vehicle.
        vehicle: u32,
        /// Start (s).
        at: f64,
    },
}

/// How often a supervisor writes its status file.
pub const STATUS_PERIOD: Duration = Duration::from_millis(500);

/// How long a rebooted vehicle stays down.
pub const REBOOT_PAUSE: Duration = Duration::from_secs(2);

impl Fault {
    /// Parses a comma-separated list, e.g. `kill-master@10,link-down:v2@20+5,reboot:v1@35`.
    pub fn parse_list(spec: &str) -> Result<Vec<Fault>, String> {
        spec.split(',').map(str::trim).filter(|s| !s.is_empty()).map(Fault::parse).collect()
    }

    fn parse(item: &str) -> Result<Fault, String> {
        let bad = |why: &str| format!("fault {item:?}: {why}");
        let (what, when) = item.split_once('@').ok_or_else(|| bad("expected KIND[:vN]@T[+D]"))?;
        let (kind, vehicle) = match what.split_once(':') {
            Some((k, v)) => {
                let tag = if k == "router-kill" { 'r' } else { 'v' };
                let n = v.strip_prefix(tag).unwrap_or(v).parse::<u32>();
                (k, Some(n.map_err(|_| bad(if tag == 'r' { "router is rN" } else { "vehicle is vN" }))?))
            }
            None => (what, None),
        };
        let (at, span) = match when.split_once('+') {
            Some((t, d)) => (t, Some(d)),
            None => (when, None),
        };
        let seconds = |s: &str| match s.trim_end_matches('s').parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
            _ => Err(bad("times are seconds ≥ 0")),
        };
        let at = seconds(at)?;
        let span = span.map(seconds).transpose()?;
        let router = vehicle.unwrap_or(0);
        let vehicle = || vehicle.ok_or_else(|| bad("needs :vN"));
        let down = match span {
            Some(d) if d > 0.0 => Some(d),
            Some(_) => return Err(bad("+D is seconds > 0")),
            None => None,
        };
        let span = || span.filter(|d| *d > 0.0).ok_or_else(|| bad("needs +D (seconds > 0)"));
        Ok(match kind {
            "kill" => Fault::Kill { vehicle: vehicle()?, at, down },
            "kill-master" => Fault::KillMaster { at, down },
            "link-down" => Fault::LinkDown { vehicle: vehicle()?, at, down: span()? },
            "flap" => Fault::Flap { vehicle: vehicle()?, at, span: span()? },
            "reboot" => Fault::Reboot { vehicle: vehicle()?, at },
            "router-kill" => Fault::RouterKill { router, at, down },
            _ => return Err(bad("kinds: kill, kill-master, link-down, flap, reboot, router-kill")),
        })
    }

    /// When it starts (s after the fleet's start).
    pub fn at(&self) -> f64 {
        match *self {
            Fault::Kill { at, .. }
            | Fault::KillMaster { at, .. }
            | Fault::LinkDown { at, .. }
            | Fault::Flap { at, .. }
            | Fault::RouterKill { at, .. }
            | Fault::Reboot { at, .. } => at,
        }
    }

    /// When it ends, if it does (s): the link back, the vehicle started again.
    pub fn end(&self) -> Option<f64> {
        match *self {
            Fault::LinkDown { at, down, .. } => Some(at + down),
            Fault::Flap { at, span, .. } => Some(at + span),
            Fault::Reboot { at, .. } => Some(at + REBOOT_PAUSE.as_secs_f64()),
            Fault::Kill { at, down, .. } | Fault::KillMaster { at, down } | Fault::RouterKill { at, down, .. } => {
                down.map(|d| at + d)
            }
        }
    }

    /// The vehicle is started again at its end (a reboot, a kill with `+D`; a router killed
    /// with `+D` is started again too, but it is no vehicle).
    pub fn restarts(&self) -> bool {
        matches!(self, Fault::Reboot { .. } | Fault::Kill { down: Some(_), .. } | Fault::KillMaster { down: Some(_), .. })
    }

    /// Needs routers (`--routers`).
    pub fn needs_routers(&self) -> bool {
        matches!(self, Fault::RouterKill { .. })
    }

    /// Needs network namespaces.
    pub fn needs_namespaces(&self) -> bool {
        matches!(self, Fault::LinkDown { .. } | Fault::Flap { .. })
    }
}

/// What a fault did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FaultOutcome {
    /// The fault as given.
    pub fault: String,
    /// The vehicle it hit (none: a router).
    pub vehicle: Option<u32>,
    /// When it started (s after the fleet's start).
    pub at_s: f64,
    /// From its start until every other live vehicle showed it: its peer row silent, or (a
    /// killed master) all of them synchronised to another master. None: not while it lasted
    /// (a flap may be too quick for a status file to show it).
    pub noticed_after_s: Option<f64>,
    /// From its end until every other live vehicle merged its scans again (its peer row active
    /// and its merged count grown). None: it has no end, or never within the run.
    pub recovered_after_s: Option<f64>,
}

/// A vehicle's clock stage counters: stratum and master id + 1.
pub fn clock_election(r: &StatusReport) -> Option<(u64, u64)> {
    use swarm_stages::clock::fleet_counters::{MASTER, STRATUM};
    let clock = r.stages.iter().find(|s| s.name == "clock")?;
    Some((clock.counters[STRATUM], clock.counters[MASTER]))
}

/// A fault in progress and what has been seen of it.
#[derive(Debug, Clone)]
pub struct Tracked {
    /// The fault.
    pub fault: Fault,
    /// The vehicle it hit (decided at its start for `kill-master`).
    pub vehicle: Option<u32>,
    /// Started at.
    pub started: Option<Instant>,
    /// Ended at.
    pub ended: Option<Instant>,
    /// Merged counts of the vehicle in the others' rows at its end.
    pub merged_at_end: Vec<(u32, u64)>,
    /// (vehicle, peer, merged) of every row a status period after a router was killed.
    pub merged_at_start: Vec<(u32, u32, u64)>,
    /// What it did.
    pub noticed_after: Option<Duration>,
    /// What it did.
    pub recovered_after: Option<Duration>,
}

impl Tracked {
    /// A fault not started yet.
    pub fn new(fault: Fault) -> Self {
        Self {
            fault,
            vehicle: None,
            started: None,
            ended: None,
            merged_at_end: Vec::new(),
            merged_at_start: Vec::new(),
            noticed_after: None,
            recovered_after: None,
        }
    }

    /// Updates what has been seen from `statuses` (by vehicle; None: no live status).
    pub fn observe(&mut self, statuses: &[Option<StatusReport>], now: Instant) {
        if let (Fault::RouterKill { .. }, Some(started)) = (self.fault, self.started) {
            return self.observe_router_kill(statuses, started, now);
        }
        let (Some(started), Some(vehicle)) = (self.started, self.vehicle) else { return };
        let others = || {
            statuses
                .iter()
                .enumerate()
                .filter(move |(k, _)| *k as u32 != vehicle)
                .filter_map(|(k, s)| Some((k as u32, s.as_ref()?)))
        };
        let row = |r: &StatusReport| r.peers.iter().find(|p| p.vehicle == vehicle).cloned();
        // Noticed while it lasts (and a status period after): a silence long after a flap ended
        // is some other silence (a vehicle driving out of range).
        let lasting = self.ended.is_none_or(|e| now.duration_since(e) <= STATUS_PERIOD * 2);
        if self.noticed_after.is_none() && lasting {
            let noticed = match self.fault {
                Fault::KillMaster { .. } => others().all(|(_, r)| {
                    r.clock.as_ref().is_some_and(|c| c.status == "synchronised")
                        && clock_election(r).is_some_and(|(_, m)| m != 0 && m != vehicle as u64 + 1)
                }),
                _ => others().all(|(_, r)| row(r).is_some_and(|p| p.state == "silent")),
            };
            if noticed && others().next().is_some() {
                self.noticed_after = Some(now.duration_since(started));
            }
        }
        if let (Some(ended), None) = (self.ended, self.recovered_after) {
            if self.merged_at_end.is_empty() {
                self.merged_at_end = others().filter_map(|(k, r)| Some((k, row(r)?.merged))).collect();
            } else if self.merged_at_end.iter().all(|&(k, before)| {
                statuses
                    .get(k as usize)
                    .and_then(|s| s.as_ref())
                    .and_then(row)
                    .is_some_and(|p| p.state == "active" && p.merged > before)
            }) {
                self.recovered_after = Some(now.duration_since(ended));
            }
        }
    }

    /// A router killed: recovered once every live vehicle merges every peer again, counted
    /// from the kill (the vehicles of that router move to the next). The merged counts are
    /// taken a status period after the kill, so no count from before it passes for traffic.
    fn observe_router_kill(&mut self, statuses: &[Option<StatusReport>], started: Instant, now: Instant) {
        if self.recovered_after.is_some() || now.duration_since(started) < STATUS_PERIOD {
            return;
        }
        let rows = || {
            statuses.iter().enumerate().filter_map(|(k, s)| Some((k as u32, s.as_ref()?))).flat_map(|(k, r)| {
                r.peers.iter().filter(|p| statuses.get(p.vehicle as usize).is_some_and(Option::is_some)).map(move |p| (k, p))
            })
        };
        if self.merged_at_start.is_empty() {
            self.merged_at_start = rows().map(|(k, p)| (k, p.vehicle, p.merged)).collect();
        } else if self.merged_at_start.iter().all(|&(k, peer, before)| {
            rows().any(|(j, p)| j == k && p.vehicle == peer && p.state == "active" && p.merged > before)
        }) {
            self.recovered_after = Some(now.duration_since(started));
        }
    }

    /// The outcome.
    pub fn outcome(&self, spec: String) -> FaultOutcome {
        FaultOutcome {
            fault: spec,
            vehicle: self.vehicle,
            at_s: self.fault.at(),
            noticed_after_s: self.noticed_after.map(|d| d.as_secs_f64()),
            recovered_after_s: self.recovered_after.map(|d| d.as_secs_f64()),
        }
    }
}

/// Prints the faults' outcomes, one row each (nothing without faults).
pub fn print_outcomes(outcomes: &[FaultOutcome]) {
    if outcomes.is_empty() {
        return;
    }
    let s = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.2} s"));
    println!("{:<52} {:>7} {:>7} {:>10} {:>10}", "fault", "vehicle", "at", "noticed", "recovered");
    for o in outcomes {
        let vehicle = o.vehicle.map_or("-".to_string(), |v| v.to_string());
        println!("{:<52} {:>7} {:>6.1}s {:>10} {:>10}", o.fault, vehicle, o.at_s, s(o.noticed_after_s), s(o.recovered_after_s));
    }
    println!("(noticed: every other vehicle shows it silent, or for a killed master all follow another; recovered: after its end, every other vehicle merges its scans again; a killed router: from the kill, every vehicle merges every peer again)");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_lists_parse_and_bad_ones_say_why() {
        let f =
            Fault::parse_list("kill-master@10, link-down:v2@20+5,flap:v1@30+6s,reboot:v1@35,kill:v3@40,kill:v2@50+8").unwrap();
        assert_eq!(
            f,
            vec![
                Fault::KillMaster { at: 10.0, down: None },
                Fault::LinkDown { vehicle: 2, at: 20.0, down: 5.0 },
                Fault::Flap { vehicle: 1, at: 30.0, span: 6.0 },
                Fault::Reboot { vehicle: 1, at: 35.0 },
                Fault::Kill { vehicle: 3, at: 40.0, down: None },
                Fault::Kill { vehicle: 2, at: 50.0, down: Some(8.0) },
            ]
        );
        assert_eq!(f[1].end(), Some(25.0));
        assert_eq!((f[4].end(), f[5].end()), (None, Some(58.0)));
        assert!(f[5].restarts() && f[3].restarts() && !f[4].restarts() && !f[1].restarts());
        let r = Fault::parse_list("router-kill@5,router-kill:r1@9+3").unwrap();
        assert_eq!(
            r,
            vec![Fault::RouterKill { router: 0, at: 5.0, down: None }, Fault::RouterKill { router: 1, at: 9.0, down: Some(3.0) }]
        );
        assert!(r[1].needs_routers() && !r[1].restarts() && r[1].end() == Some(12.0));
        for (bad, why) in [
            ("kill@3", "needs :vN"),
            ("link-down:v1@3", "needs +D"),
            ("kill:vx@3", "vehicle is vN"),
            ("kill:v1@-3", "seconds"),
            ("router-kill:x1@5", "router is rN"),
            ("melt:v1@5", "kinds"),
            ("kill:v1", "KIND"),
        ] {
            let e = Fault::parse_list(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
}
