//! The `fleet` role: every vehicle serves fleet time and follows the elected master
//! ([`crate::election`]), over one UDP socket: requests from other vehicles are answered, and
//! replies to this vehicle's requests are sampled — one filter per configured server, all of
//! them polled all the time, so that a change of master needs no warm-up.

use std::io;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use crate::client::{Client, Dropped, MAX_DATAGRAM};
use crate::election::{choice, Candidate, Choice, Rank};
use crate::filter::{Estimate, FilterConfig, MinDelayFilter, Status};
use crate::net::StampedSocket;
use crate::packet::{from_ntp_near, Mode, Packet};
use crate::server::{Server, ServerCounters, ServerIdentity};
use crate::soft_clock::SoftClock;

/// Settings of the fleet role.
#[derive(Debug, Clone)]
pub struct FleetConfig {
    /// Where to answer (the address the other vehicles have in their `servers`).
    pub listen: SocketAddr,
    /// The other vehicles' clock services and any fixed infrastructure servers.
    pub servers: Vec<SocketAddr>,
    /// This vehicle's rank in the election.
    pub rank: Rank,
    /// Time between requests to each server.
    pub poll_interval: Duration,
    /// Round trips longer than this are absurd.
    pub max_delay: Duration,
    /// A server that has not answered for this long is gone.
    pub silent_after: Duration,
    /// The bound a master claims for its own clock (ns).
    pub master_bound_ns: i64,
    /// The clock being disciplined: the host clock, or a simulated vehicle clock.
    pub local_clock: SoftClock,
    /// Filter parameters (one filter per server).
    pub filter: FilterConfig,
}

/// One configured server as this vehicle sees it.
#[derive(Debug, Clone)]
pub struct Peer {
    /// Its address.
    pub address: SocketAddr,
    /// Protocol state and counters of the requests to it.
    pub client: Client,
    /// Its samples.
    pub filter: MinDelayFilter,
    /// What its last authentic reply said.
    pub candidate: Candidate,
    /// Its stratum then.
    pub stratum: u8,
    /// Its bound then (root dispersion, ns).
    pub root_dispersion_ns: i64,
    /// Its master reign ([`swarm_schemas::master_reign`]) when it is a fleet master; else 0.
    pub reign: u64,
    last_heard: Option<Instant>,
}

/// Fleet time as this vehicle holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Holding {
    /// None yet.
    Nothing,
    /// The fleet's master: fleet = local + offset + drift·(local − reference), within `bound_ns`.
    /// From its own clock at the fleet's cold start (0, 0); after a failover, the estimate it had
    /// of the lost master's time, kept, its bound then added to the claimed one. While it hears
    /// no other server (`alone_since`, local ns) nobody can check its clock: its bound grows at
    /// the filter's `max_drift_ppm` and its status is holdover.
    Master {
        /// fleet − local at `local_reference_ns` (ns).
        offset_ns: i64,
        /// Rate of fleet against local (ppb).
        drift_ppb: f64,
        /// Local instant of the offset.
        local_reference_ns: i64,
        /// The bound claimed at `local_reference_ns`.
        bound_ns: i64,
        /// Its growth (ns per s): after a failover, the uncertainty of the drift learnt from the
        /// lost master (the fleet time held is extrapolated with it); 0 on its own clock.
        growth_ns_per_s: f64,
        /// Local instant since which it has heard no other server.
        alone_since: Option<i64>,
        /// The fleet second its reign began: sent as the reference timestamp of its replies,
        /// so that its followers' stamps name the reign ([`swarm_schemas::master_reign`]).
        reign_s: i64,
    },
    /// Following the server of this index.
    Following(usize),
}

/// The fleet role on its socket.
pub struct FleetLoop {
    socket: StampedSocket,
    /// Settings.
    pub config: FleetConfig,
    /// The configured servers, in order.
    pub peers: Vec<Peer>,
    /// Counters of the requests answered.
    pub server_counters: ServerCounters,
    /// Replies from an address that is no configured server.
    pub unknown_sender: u64,
    holding: Holding,
    /// The second of this vehicle's last reign: a new one starts at least a second later.
    last_reign_s: i64,
    started: Instant,
    next_poll: Instant,
    buf: Box<[u8; MAX_DATAGRAM + 1]>,
}

impl FleetLoop {
    /// Binds `config.listen`.
    pub fn bind(config: FleetConfig) -> io::Result<Self> {
        let seed = crate::soft_clock::host_now_ns() as u64 ^ u64::from(std::process::id());
        let peers = config
            .servers
            .iter()
            .enumerate()
            .map(|(i, &address)| Peer {
                address,
                client: Client::new(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15), config.max_delay.as_nanos() as i64),
                filter: MinDelayFilter::new(config.filter),
                candidate: Candidate { rank: Rank::INFRASTRUCTURE, alive: false, has_time: false, master: false, bound_ns: 0 },
                stratum: 16,
                root_dispersion_ns: 0,
                reign: 0,
                last_heard: None,
            })
            .collect();
        Ok(Self {
            socket: StampedSocket::bind(config.listen)?,
            config,
            peers,
            server_counters: ServerCounters::default(),
            unknown_sender: 0,
            holding: Holding::Nothing,
            last_reign_s: i64::MIN,
            started: Instant::now(),
            next_poll: Instant::now(),
            buf: Box::new([0; MAX_DATAGRAM + 1]),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// What this vehicle holds now.
    pub fn holding(&self) -> Holding {
        self.holding
    }

    /// This vehicle's stratum: 1 as the master, one more than its server's when following,
    /// 16 (unsynchronised) without fleet time.
    pub fn stratum(&self) -> u8 {
        match self.holding {
            Holding::Nothing => 16,
            Holding::Master { .. } => 1,
            Holding::Following(i) => self.peers[i].stratum.saturating_add(1).min(15),
        }
    }

    /// The rank of the master this vehicle takes its time from (itself as the master).
    pub fn master_rank(&self) -> Option<Rank> {
        match self.holding {
            Holding::Nothing => None,
            Holding::Master { .. } => Some(self.config.rank),
            Holding::Following(i) => Some(self.peers[i].candidate.rank),
        }
    }

    /// Fleet time at local instant `local_ns`: fleet − local, drift, bound (with the followed
    /// server's own bound) and status.
    pub fn estimate(&self, local_ns: i64) -> Estimate {
        match self.holding {
            Holding::Nothing => {
                Estimate { offset_ns: 0, local_ns, drift_ppb: 0.0, error_bound_ns: i64::MAX, status: Status::Unsynchronised }
            }
            Holding::Master { offset_ns, drift_ppb, local_reference_ns, bound_ns, growth_ns_per_s, alone_since, .. } => {
                let since = (local_ns - local_reference_ns) as f64;
                let grown = (growth_ns_per_s * 1e-9 * since.max(0.0)) as i64;
                let alone = alone_since.map_or(0, |t| drift_growth_ns(self.config.filter.max_drift_ppm, local_ns - t));
                Estimate {
                    offset_ns: offset_ns + (drift_ppb * 1e-9 * since) as i64,
                    local_ns,
                    drift_ppb,
                    error_bound_ns: bound_ns.saturating_add(grown).saturating_add(alone),
                    status: if alone_since.is_some() { Status::Holdover } else { Status::Synchronised },
                }
            }
            Holding::Following(i) => {
                let peer = &self.peers[i];
                let mut e = peer.filter.estimate(local_ns);
                e.error_bound_ns = e.error_bound_ns.saturating_add(peer.root_dispersion_ns);
                e
            }
        }
    }

    /// The part of [`Self::estimate`]'s bound that is the master's own, and the master's reign:
    /// a master's whole bound is its own share; a follower of a fleet master has that master's
    /// bound as it last said it. A follower of a follower, or of a server outside the fleet,
    /// knows no share: (0, 0), and its whole bound counts.
    pub fn master_share(&self, local_ns: i64) -> (i64, u64) {
        match self.holding {
            Holding::Nothing => (0, 0),
            Holding::Master { reign_s, .. } => {
                (self.estimate(local_ns).error_bound_ns, swarm_schemas::master_reign(self.config.rank.id, reign_s))
            }
            Holding::Following(i) => {
                let peer = &self.peers[i];
                if peer.reign == 0 {
                    (0, 0)
                } else {
                    (peer.root_dispersion_ns, peer.reign)
                }
            }
        }
    }

    /// A new reign's second: the fleet second now, later than this vehicle's last reign.
    fn new_reign(&mut self, fleet_ns: i64) -> i64 {
        self.last_reign_s = fleet_ns.div_euclid(1_000_000_000).max(self.last_reign_s.saturating_add(1));
        self.last_reign_s
    }

    /// Runs the election on what the servers last said (see [`choice`]); returns the new holding
    /// when it changed.
    pub fn elect(&mut self) -> Option<Holding> {
        let now = Instant::now();
        let silent_after = self.config.silent_after;
        for p in &mut self.peers {
            p.candidate.alive = p.last_heard.is_some_and(|t| now.duration_since(t) < silent_after);
        }
        let local = self.config.local_clock.now();
        let alone = !self.peers.iter().any(|p| p.candidate.alive);
        let max_drift_ppm = self.config.filter.max_drift_ppm;
        if let Holding::Master { bound_ns, alone_since, .. } = &mut self.holding {
            match (alone, *alone_since) {
                (true, None) => *alone_since = Some(local),
                (false, Some(t)) => {
                    *bound_ns = bound_ns.saturating_add(drift_growth_ns(max_drift_ppm, local - t));
                    *alone_since = None;
                }
                _ => {}
            }
        }
        let current = self.estimate(local);
        let own = Candidate {
            rank: self.config.rank,
            alive: true,
            has_time: current.status != Status::Unsynchronised,
            master: matches!(self.holding, Holding::Master { .. }),
            bound_ns: current.error_bound_ns,
        };
        let candidates: Vec<Candidate> = self.peers.iter().map(|p| p.candidate).collect();
        let next = match choice(own, &candidates) {
            Choice::Master => match self.holding {
                master @ Holding::Master { .. } => master,
                // Not before every server had a chance to answer: a vehicle that starts into a
                // running fleet must not serve its own clock.
                Holding::Nothing if now.duration_since(self.started) < silent_after => Holding::Nothing,
                // The fleet's cold start: this clock is fleet time.
                Holding::Nothing => Holding::Master {
                    offset_ns: 0,
                    drift_ppb: 0.0,
                    local_reference_ns: local,
                    bound_ns: self.config.master_bound_ns,
                    growth_ns_per_s: 0.0,
                    alone_since: alone.then_some(local),
                    reign_s: self.new_reign(local),
                },
                // A failover: go on with the fleet time held, so the fleet is not stepped.
                Holding::Following(i) => Holding::Master {
                    offset_ns: current.offset_ns,
                    drift_ppb: current.drift_ppb,
                    local_reference_ns: local,
                    bound_ns: current.error_bound_ns.saturating_add(self.config.master_bound_ns),
                    growth_ns_per_s: self.peers[i].filter.drift_uncertainty_ppb(),
                    alone_since: alone.then_some(local),
                    reign_s: self.new_reign(local + current.offset_ns),
                },
            },
            Choice::Follow(i) => Holding::Following(i),
            Choice::Wait => Holding::Nothing,
        };
        (next != self.holding).then(|| {
            self.holding = next;
            next
        })
    }

    /// Sends the requests that are due and handles datagrams until one reply was sampled or
    /// `until` passes; returns whether a reply was sampled.
    pub fn step(&mut self, until: Instant) -> io::Result<bool> {
        loop {
            let now = Instant::now();
            if now >= self.next_poll {
                for p in self.peers.iter_mut().filter(|p| !p.client.denied) {
                    let request = p.client.request(self.config.local_clock.now());
                    // A send error (no route yet, server down) is a lost request, counted as such.
                    let _ = self.socket.send_to(&request, p.address);
                }
                self.next_poll += self.config.poll_interval;
                if self.next_poll < now {
                    self.next_poll = now + self.config.poll_interval; // fell behind: do not burst
                }
            }
            if now >= until {
                return Ok(false);
            }
            let deadline = until.min(self.next_poll);
            let Some(d) = self.socket.recv(&mut self.buf[..], deadline.saturating_duration_since(now))? else { continue };
            let len = if d.truncated { usize::MAX } else { d.len };
            let local_rx = self.config.local_clock.at(d.host_rx_ns);
            let packet = if len <= MAX_DATAGRAM { Packet::decode(&self.buf[..len]).ok() } else { None };
            if packet.is_some_and(|p| p.mode == Mode::Client) {
                self.answer(len, d.from, local_rx);
                continue;
            }
            let Some(i) = self.peers.iter().position(|p| p.address == d.from) else {
                self.unknown_sender += 1;
                continue;
            };
            let peer = &mut self.peers[i];
            let result = peer.client.on_datagram(&self.buf[..], len, local_rx);
            // An authentic reply (it echoed our nonce) says who the server is and whether it has
            // fleet time, also when it has none.
            if let (Ok(_) | Err(Dropped::ServerUnsynchronised), Some(p)) = (&result, packet) {
                peer.last_heard = Some(Instant::now());
                let rank = Rank::from_reference_id(p.reference_id);
                peer.candidate.rank = rank;
                peer.candidate.has_time = result.is_ok();
                // A server outside the fleet (no rank of ours) is a reference, as a master is.
                peer.candidate.master = p.stratum == 1 || rank == Rank::INFRASTRUCTURE;
                peer.candidate.bound_ns = p.root_dispersion_ns;
                peer.stratum = p.stratum;
                peer.root_dispersion_ns = p.root_dispersion_ns;
                // A fleet master's reference timestamp is the whole second its reign began.
                peer.reign = if p.stratum == 1 && rank != Rank::INFRASTRUCTURE && result.is_ok() {
                    let began = from_ntp_near(p.reference_ts, local_rx);
                    swarm_schemas::master_reign(rank.id, began.div_euclid(1_000_000_000))
                } else {
                    0
                };
            }
            if let Ok(exchange) = result {
                peer.filter.add(&exchange);
                return Ok(true);
            }
        }
    }

    /// Answers a request (its bytes in the buffer) with this vehicle's fleet time: unsynchronised
    /// (leap 3) while it holds none.
    fn answer(&mut self, len: usize, to: SocketAddr, local_rx: i64) {
        let clock = self.config.local_clock;
        let e = self.estimate(local_rx);
        let synchronised = e.status != Status::Unsynchronised;
        let identity = ServerIdentity {
            leap: if synchronised { 0 } else { 3 },
            stratum: self.stratum(),
            reference_id: self.config.rank.reference_id(),
            root_dispersion_ns: if synchronised { e.error_bound_ns } else { 0 },
            reference_ns: match self.holding {
                Holding::Master { reign_s, .. } => Some(reign_s.saturating_mul(1_000_000_000)),
                _ => None,
            },
        };
        let fleet_at = |local: i64| local + e.offset_ns + (e.drift_ppb * 1e-9 * (local - local_rx) as f64) as i64;
        let mut server = Server { identity, counters: self.server_counters };
        if let Some(reply) = server.reply(&self.buf[..], len, fleet_at(local_rx), || fleet_at(clock.now())) {
            // A client that vanished is not our failure.
            let _ = self.socket.send_to(&reply, to);
        }
        self.server_counters = server.counters;
    }
}

/// How far a clock may drift in `dt_ns` at `max_drift_ppm` (ns).
fn drift_growth_ns(max_drift_ppm: f64, dt_ns: i64) -> i64 {
    (max_drift_ppm * 1e-6 * dt_ns.max(0) as f64) as i64
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    /// A vehicle's fleet loop running on its own thread, electing after every step.
    struct Vehicle {
        fleet: Arc<Mutex<FleetLoop>>,
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
    }

    impl Vehicle {
        fn start(id: u16, ports: &[u16], clock: SoftClock) -> Self {
            let address = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
            let config = FleetConfig {
                listen: address(ports[id as usize]),
                servers: ports.iter().enumerate().filter(|&(k, _)| k != id as usize).map(|(_, &p)| address(p)).collect(),
                rank: Rank { priority: 128, id },
                poll_interval: Duration::from_millis(20),
                max_delay: Duration::from_millis(500),
                silent_after: Duration::from_millis(200),
                master_bound_ns: 10_000,
                local_clock: clock,
                filter: FilterConfig { holdover_after_ns: 400_000_000, ..FilterConfig::default() },
            };
            let fleet = Arc::new(Mutex::new(FleetLoop::bind(config).unwrap()));
            let stop = Arc::new(AtomicBool::new(false));
            let (f, s) = (fleet.clone(), stop.clone());
            let thread = std::thread::spawn(move || {
                while !s.load(Ordering::SeqCst) {
                    {
                        let mut f = f.lock().unwrap();
                        f.step(Instant::now() + Duration::from_millis(10)).unwrap();
                        f.elect();
                    }
                    std::thread::sleep(Duration::from_millis(1)); // lets the test look in
                }
            });
            Self { fleet, stop, thread: Some(thread) }
        }

        /// (holding, fleet time − host now, bound) of this vehicle.
        fn state(&self) -> (Holding, i64, i64) {
            let f = self.fleet.lock().unwrap();
            let host = crate::soft_clock::host_now_ns();
            let local = f.config.local_clock.at(host);
            let e = f.estimate(local);
            (f.holding(), local + e.offset_ns - host, e.error_bound_ns)
        }

        /// (the master's share of this vehicle's bound, its reign, the whole bound).
        fn share(&self) -> (i64, u64, i64) {
            let f = self.fleet.lock().unwrap();
            let local = f.config.local_clock.now();
            let (share, reign) = f.master_share(local);
            (share, reign, f.estimate(local).error_bound_ns)
        }
    }

    impl Drop for Vehicle {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::SeqCst);
            if let Some(t) = self.thread.take() {
                t.join().unwrap();
            }
        }
    }

    #[test]
    fn three_vehicles_on_loopback_elect_follow_fail_over_and_take_a_returner_in() {
        let ports: Vec<u16> =
            (0..3).map(|_| std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()).collect();
        // Vehicle 0's clock is the host's; 1 and 2 run 50 ms fast at +20 ppm and 30 ms slow.
        let clocks = [SoftClock::HOST, SoftClock::with_error(50_000_000, 20.0), SoftClock::with_error(-30_000_000, -10.0)];
        let mut v: Vec<Option<Vehicle>> = (0..3).map(|k| Some(Vehicle::start(k as u16, &ports, clocks[k]))).collect();
        let settle = |v: &[Option<Vehicle>], want: &dyn Fn(&[(Holding, i64, i64)]) -> bool| {
            let deadline = Instant::now() + Duration::from_secs(5);
            loop {
                let states: Vec<_> = v.iter().flatten().map(Vehicle::state).collect();
                if want(&states) {
                    return states;
                }
                assert!(Instant::now() < deadline, "not reached: {states:?}");
                std::thread::sleep(Duration::from_millis(20));
            }
        };
        let within_bound = |s: &[(Holding, i64, i64)]| s.iter().all(|&(_, e, b)| e.abs() <= b && b < 1_000_000);
        // Cold start: vehicle 0 (best rank) starts fleet time; 1 and 2 follow it (index 0).
        let s = settle(&v, &|s| matches!(s[0].0, Holding::Master { .. }) && s[1..].iter().all(|x| x.0 == Holding::Following(0)));
        assert!(within_bound(&s), "{s:?}");
        // Every stamp names vehicle 0's reign; its whole bound is the master's share, and each
        // follower's share is what vehicle 0 claims, part of its own bound.
        let shares: Vec<_> = v.iter().flatten().map(Vehicle::share).collect();
        let first_reign = shares[0].1;
        assert!(first_reign != 0 && shares.iter().all(|s| s.1 == first_reign), "{shares:?}");
        assert_eq!(first_reign >> 48, 1, "vehicle 0's reign");
        assert!(shares[0].0 == shares[0].2 && shares[1..].iter().all(|s| s.0 > 0 && s.0 < s.2), "{shares:?}");
        std::thread::sleep(Duration::from_millis(500)); // a drift fit to carry over
                                                        // Vehicle 0 goes: vehicle 1 takes over on the fleet time it had; 2 follows it (index 1).
        v[0] = None;
        let s = settle(&v, &|s| matches!(s[0].0, Holding::Master { .. }) && s[1].0 == Holding::Following(1));
        assert!(within_bound(&s), "{s:?}");
        // A new reign, vehicle 1's, that vehicle 2 names too once the new master answered it
        // (until then its share is unknown and its whole bound counts).
        let deadline = Instant::now() + Duration::from_secs(2);
        let shares = loop {
            let shares: Vec<_> = v.iter().flatten().map(Vehicle::share).collect();
            if shares[1].1 == shares[0].1 || Instant::now() > deadline {
                break shares;
            }
            assert_eq!(shares[1].1, 0, "a follower names its master's reign or none: {shares:?}");
            std::thread::sleep(Duration::from_millis(5));
        };
        assert!(shares[0].1 != first_reign && shares[0].1 >> 48 == 2 && shares[1].1 == shares[0].1, "{shares:?}");
        // Vehicle 0 returns without fleet time: it follows the live master (index 0: vehicle 1),
        // and vehicle 1 stays the master.
        v[0] = Some(Vehicle::start(0, &ports, clocks[0]));
        let s = settle(&v, &|s| s[0].0 == Holding::Following(0) && matches!(s[1].0, Holding::Master { .. }));
        assert!(within_bound(&s), "{s:?}");
    }
}
