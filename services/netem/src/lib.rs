//! A userspace UDP delay proxy: what `tc qdisc … netem` would do, for kernels without sch_netem.
//!
//! Clients send to the proxy's front address; each client gets its own upstream socket, so the
//! server sees one peer per client and replies find their way back. Every datagram is delayed
//! (or lost) by the model of its direction — `up` client → server, `down` server → client —
//! drawn from a generator seeded per direction, so a run is reproducible for a given seed and
//! packet order. Delays are independent per packet, so jitter reorders packets, as netem does.
//! One thread, woken by the sockets or by the next due packet (`ppoll` with a ns timeout).
#![deny(missing_docs)]

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Exp, Normal};

/// Delay of one datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delay {
    /// Always `ms`.
    Constant {
        /// Delay (ms).
        ms: f64,
    },
    /// Normal, clipped at 0 (netem `delay MEAN JITTER distribution normal`).
    Normal {
        /// Mean (ms).
        mean_ms: f64,
        /// Standard deviation (ms).
        std_ms: f64,
    },
    /// WLAN-like: a floor, an exponential queueing tail and occasional bursts (retries,
    /// contention) uniform up to `burst_max_ms`.
    Bursty {
        /// Floor (ms).
        base_ms: f64,
        /// Mean of the exponential part (ms).
        exp_mean_ms: f64,
        /// Probability of a burst.
        burst_probability: f64,
        /// Largest burst (ms).
        burst_max_ms: f64,
    },
}

/// The model of one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    /// Delay.
    pub delay: Delay,
    /// Probability that a datagram is lost.
    pub loss: f64,
    /// Deliver in arrival order: a datagram waits behind a delayed earlier one, as on a WLAN,
    /// whose MAC retries a frame before the next (head-of-line). Off: each datagram keeps its own
    /// delay and may overtake (netem's behaviour with jitter).
    pub in_order: bool,
}

/// Both directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    /// Client → server.
    pub up: Link,
    /// Server → client.
    pub down: Link,
}

/// A model string that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad link model {0:?}: use const:MS, normal:MEAN,STD or bursty:BASE,EXP_MEAN,P,MAX (ms), optionally followed by /loss=P")]
pub struct ModelError(pub String);

impl Link {
    /// No delay, no loss.
    pub const PERFECT: Self = Self { delay: Delay::Constant { ms: 0.0 }, loss: 0.0, in_order: false };

    /// Parses `const:MS`, `normal:MEAN,STD` or `bursty:BASE,EXP_MEAN,P,MAX`, each optionally
    /// followed by `/loss=P`.
    pub fn parse(text: &str) -> Result<Self, ModelError> {
        let err = || ModelError(text.to_string());
        let (model, loss) = match text.split_once("/loss=") {
            Some((m, l)) => (m, l.trim().parse::<f64>().map_err(|_| err())?),
            None => (text, 0.0),
        };
        let (kind, args) = model.split_once(':').ok_or_else(err)?;
        let v: Vec<f64> = args.split(',').map(|a| a.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| err())?;
        let delay = match (kind.trim(), v.as_slice()) {
            ("const", [ms]) => Delay::Constant { ms: *ms },
            ("normal", [mean_ms, std_ms]) => Delay::Normal { mean_ms: *mean_ms, std_ms: *std_ms },
            ("bursty", [base_ms, exp_mean_ms, burst_probability, burst_max_ms]) => Delay::Bursty {
                base_ms: *base_ms,
                exp_mean_ms: *exp_mean_ms,
                burst_probability: *burst_probability,
                burst_max_ms: *burst_max_ms,
            },
            _ => return Err(err()),
        };
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        let valid = ok(loss)
            && loss <= 1.0
            && match delay {
                Delay::Constant { ms } => ok(ms),
                Delay::Normal { mean_ms, std_ms } => ok(mean_ms) && ok(std_ms),
                Delay::Bursty { base_ms, exp_mean_ms, burst_probability, burst_max_ms } => {
                    ok(base_ms) && exp_mean_ms > 0.0 && ok(exp_mean_ms) && ok(burst_max_ms) && burst_probability <= 1.0
                }
            };
        if !valid {
            return Err(err());
        }
        Ok(Self { delay, loss, in_order: false })
    }

    /// Draws the fate of one datagram: its delay, or `None` when it is lost.
    pub fn draw(&self, rng: &mut impl Rng) -> Option<Duration> {
        if self.loss > 0.0 && rng.random::<f64>() < self.loss {
            return None;
        }
        let ms = match self.delay {
            Delay::Constant { ms } => ms,
            Delay::Normal { mean_ms, std_ms } => Normal::new(mean_ms, std_ms).map_or(mean_ms, |n| n.sample(rng)).max(0.0),
            Delay::Bursty { base_ms, exp_mean_ms, burst_probability, burst_max_ms } => {
                let tail = Exp::new(1.0 / exp_mean_ms).map_or(0.0, |e| e.sample(rng));
                let burst = if rng.random::<f64>() < burst_probability { rng.random::<f64>() * burst_max_ms } else { 0.0 };
                base_ms + tail + burst
            }
        };
        Some(Duration::from_secs_f64(ms / 1e3))
    }
}

impl Profile {
    /// Names of the built-in profiles.
    pub const NAMES: [&'static str; 5] = ["ideal", "normal-5-3", "busy-wlan", "asym-bursty", "asym-mirror"];

    /// A built-in profile: `ideal` (no added delay), `normal-5-3` (netem-like 5 ± 3 ms each
    /// way) or `busy-wlan` (asymmetric and bursty: up 1 ms + exp 4 ms + 5 % bursts ≤ 20 ms, down
    /// 1 ms + exp 1 ms + 2 % bursts ≤ 10 ms; 1 % loss each way) or `asym-bursty` (up 2 ms + exp
    /// 3 ms + 10 % bursts ≤ 15 ms, down 0.5 ms + exp 0.5 ms + 2 % bursts ≤ 4 ms; 1 % loss) or
    /// `asym-mirror` (the same with the floors swapped: up 0.5 ms, down 2 ms).
    pub fn named(name: &str) -> Option<Self> {
        let normal = Link { delay: Delay::Normal { mean_ms: 5.0, std_ms: 3.0 }, loss: 0.0, in_order: false };
        let bursty = |base_ms, exp_mean_ms, burst_probability, burst_max_ms| Link {
            delay: Delay::Bursty { base_ms, exp_mean_ms, burst_probability, burst_max_ms },
            loss: 0.01,
            in_order: false,
        };
        match name {
            "ideal" => Some(Self { up: Link::PERFECT, down: Link::PERFECT }),
            "normal-5-3" => Some(Self { up: normal, down: normal }),
            "busy-wlan" => Some(Self { up: bursty(1.0, 4.0, 0.05, 20.0), down: bursty(1.0, 1.0, 0.02, 10.0) }),
            // Asymmetric floors and burst rates: a loaded uplink (2 ms floor, 10 % bursts ≤ 15 ms)
            // against a light downlink (0.5 ms floor, 2 % bursts ≤ 4 ms).
            "asym-bursty" => Some(Self { up: bursty(2.0, 3.0, 0.10, 15.0), down: bursty(0.5, 0.5, 0.02, 4.0) }),
            // The floors swapped, all else equal. Both directions' draws are the same as
            // asym-bursty's, each shifted by a constant: to any two-way exchange the two profiles
            // look identical except for a 1.5 ms clock offset — which no estimator can see.
            "asym-mirror" => Some(Self { up: bursty(0.5, 3.0, 0.10, 15.0), down: bursty(2.0, 0.5, 0.02, 4.0) }),
            _ => None,
        }
    }
}

/// Datagrams seen by a running proxy.
#[derive(Debug, Default)]
pub struct ProxyCounters {
    /// Forwarded client → server.
    pub up_forwarded: AtomicU64,
    /// Lost client → server.
    pub up_lost: AtomicU64,
    /// Forwarded server → client.
    pub down_forwarded: AtomicU64,
    /// Lost server → client.
    pub down_lost: AtomicU64,
    /// Client mappings recycled because `MAX_CLIENTS` were in use (the least recently active
    /// goes, as a NAT expires a mapping; its datagrams in flight are lost with it).
    pub clients_evicted: AtomicU64,
}

/// A running proxy; stops when dropped.
pub struct Proxy {
    front: SocketAddr,
    counters: Arc<ProxyCounters>,
    stop: Arc<AtomicBool>,
    wake: UnixDatagram,
    thread: Option<JoinHandle<io::Result<()>>>,
}

/// Most client mappings one proxy holds at once (each has an upstream socket). A client that
/// sends from a new port per request (chronyd's default) takes a new mapping each time; the least
/// recently active one is recycled.
pub const MAX_CLIENTS: usize = 64;
const MAX_DATAGRAM: usize = 65_536;

impl Proxy {
    /// Listens on `listen` and forwards to `upstream` through `profile`.
    pub fn start(listen: SocketAddr, upstream: SocketAddr, profile: Profile, seed: u64) -> io::Result<Self> {
        let front = UdpSocket::bind(listen)?;
        let front_addr = front.local_addr()?;
        let (wake, wake_rx) = UnixDatagram::pair()?;
        let counters = Arc::new(ProxyCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (counters.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("netem".into())
            .spawn(move || forward(front, upstream, profile, seed, &c, &s, wake_rx))?;
        Ok(Self { front: front_addr, counters, stop, wake, thread: Some(thread) })
    }

    /// The address clients send to.
    pub fn front_addr(&self) -> SocketAddr {
        self.front
    }

    /// Counters so far.
    pub fn counters(&self) -> &ProxyCounters {
        &self.counters
    }

    /// Stops the proxy and returns its thread's result.
    pub fn stop(mut self) -> io::Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> io::Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        let _ = self.wake.send(&[1]);
        match self.thread.take() {
            Some(t) => t.join().unwrap_or_else(|_| Err(io::Error::other("netem thread panicked"))),
            None => Ok(()),
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The due instant of a datagram drawn to be due at `drawn`: never before the previous one on an
/// in-order link.
fn in_order_due(in_order: bool, last: &mut Instant, drawn: Instant) -> Instant {
    let due = if in_order { drawn.max(*last) } else { drawn };
    *last = due;
    due
}

struct Pending {
    due: Instant,
    seq: u64,
    /// Client index; `up` goes to the server through that client's upstream socket.
    client: usize,
    up: bool,
    data: Vec<u8>,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.due, self.seq) == (other.due, other.seq)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.due, self.seq).cmp(&(other.due, other.seq))
    }
}

fn forward(
    front: UdpSocket,
    upstream: SocketAddr,
    profile: Profile,
    seed: u64,
    counters: &ProxyCounters,
    stop: &AtomicBool,
    wake: UnixDatagram,
) -> io::Result<()> {
    front.set_nonblocking(true)?;
    wake.set_nonblocking(true)?;
    let mut up_rng = StdRng::seed_from_u64(seed ^ 0x5550);
    let mut down_rng = StdRng::seed_from_u64(seed ^ 0x444f_574e);
    let mut clients: Vec<(SocketAddr, UdpSocket)> = Vec::new();
    let mut index: HashMap<SocketAddr, usize> = HashMap::new();
    let mut queue: BinaryHeap<Reverse<Pending>> = BinaryHeap::new();
    let mut buf = vec![0u8; MAX_DATAGRAM];
    let mut seq = 0u64;
    // Per client: the latest due instant of each direction (up, down), for in-order links.
    let mut last_due: Vec<[Instant; 2]> = Vec::new();
    let mut last_active: Vec<Instant> = Vec::new();
    let unspecified: SocketAddr = match upstream {
        SocketAddr::V4(_) => "0.0.0.0:0".parse().expect("literal"),
        SocketAddr::V6(_) => "[::]:0".parse().expect("literal"),
    };
    while !stop.load(Ordering::SeqCst) {
        let mut fds: Vec<libc::pollfd> = [wake.as_raw_fd(), front.as_raw_fd()]
            .into_iter()
            .chain(clients.iter().map(|(_, s)| s.as_raw_fd()))
            .map(|fd| libc::pollfd { fd, events: libc::POLLIN, revents: 0 })
            .collect();
        let timeout = queue.peek().map(|Reverse(p)| p.due.saturating_duration_since(Instant::now()));
        let ts = timeout.map(|d| libc::timespec { tv_sec: d.as_secs() as libc::time_t, tv_nsec: d.subsec_nanos() as _ });
        // SAFETY: fds is a live array of pollfd; ts lives across the call.
        let r = unsafe {
            libc::ppoll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                ts.as_ref().map_or(std::ptr::null(), |t| t),
                std::ptr::null(),
            )
        };
        if r < 0 {
            let e = io::Error::last_os_error();
            if e.kind() != io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
        let arrived = Instant::now();
        // Client → proxy.
        while let Ok((n, from)) = front.recv_from(&mut buf) {
            let client = match index.get(&from) {
                Some(&i) => i,
                None => {
                    let s = UdpSocket::bind(unspecified)?;
                    s.connect(upstream)?;
                    s.set_nonblocking(true)?;
                    if clients.len() < MAX_CLIENTS {
                        clients.push((from, s));
                        last_due.push([arrived; 2]);
                        last_active.push(arrived);
                        clients.len() - 1
                    } else {
                        let i = (0..clients.len()).min_by_key(|&i| last_active[i]).expect("MAX_CLIENTS > 0");
                        index.remove(&clients[i].0);
                        queue.retain(|Reverse(p)| p.client != i);
                        clients[i] = (from, s);
                        last_due[i] = [arrived; 2];
                        counters.clients_evicted.fetch_add(1, Ordering::Relaxed);
                        i
                    }
                }
            };
            index.insert(from, client);
            last_active[client] = arrived;
            match profile.up.draw(&mut up_rng) {
                Some(d) => {
                    seq += 1;
                    let due = in_order_due(profile.up.in_order, &mut last_due[client][0], arrived + d);
                    queue.push(Reverse(Pending { due, seq, client, up: true, data: buf[..n].to_vec() }));
                }
                None => {
                    counters.up_lost.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        // Server → proxy, per client.
        for (i, (_, s)) in clients.iter().enumerate() {
            while let Ok(n) = s.recv(&mut buf) {
                match profile.down.draw(&mut down_rng) {
                    Some(d) => {
                        seq += 1;
                        let due = in_order_due(profile.down.in_order, &mut last_due[i][1], arrived + d);
                        queue.push(Reverse(Pending { due, seq, client: i, up: false, data: buf[..n].to_vec() }));
                    }
                    None => {
                        counters.down_lost.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        while wake.recv(&mut buf).is_ok() {}
        // Deliver what is due.
        let now = Instant::now();
        while queue.peek().is_some_and(|Reverse(p)| p.due <= now) {
            let Reverse(p) = queue.pop().expect("peeked");
            let (addr, socket) = &clients[p.client];
            // A send error (e.g. ICMP port unreachable of an earlier datagram) is the link's loss.
            // Counted before sending, so whoever receives the datagram sees it counted.
            if p.up {
                counters.up_forwarded.fetch_add(1, Ordering::SeqCst);
                let _ = socket.send(&p.data);
            } else {
                counters.down_forwarded.fetch_add(1, Ordering::SeqCst);
                let _ = front.send_to(&p.data, addr);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_parse_and_bad_ones_are_named() {
        assert_eq!(Link::parse("const:2").unwrap(), Link { delay: Delay::Constant { ms: 2.0 }, loss: 0.0, in_order: false });
        assert_eq!(
            Link::parse("normal:5,3/loss=0.1").unwrap(),
            Link { delay: Delay::Normal { mean_ms: 5.0, std_ms: 3.0 }, loss: 0.1, in_order: false }
        );
        assert!(matches!(Link::parse("bursty:1,4,0.05,20").unwrap().delay, Delay::Bursty { .. }));
        for bad in ["", "const", "const:-1", "normal:5", "bursty:1,0,0.1,2", "fast:1", "const:1/loss=2", "const:nan"] {
            assert!(Link::parse(bad).is_err(), "{bad}");
        }
        for name in Profile::NAMES {
            assert!(Profile::named(name).is_some());
        }
    }

    #[test]
    fn draws_are_reproducible_and_have_the_model_statistics() {
        let link = Link::parse("bursty:1,4,0.05,20/loss=0.01").unwrap();
        let draw = |seed| {
            let mut rng = StdRng::seed_from_u64(seed);
            (0..20_000).map(|_| link.draw(&mut rng)).collect::<Vec<_>>()
        };
        let a = draw(5);
        assert_eq!(a, draw(5));
        assert_ne!(a, draw(6));
        let kept: Vec<f64> = a.iter().flatten().map(|d| d.as_secs_f64() * 1e3).collect();
        let lost = a.len() - kept.len();
        assert!((100..300).contains(&lost), "lost {lost} of 20000 at 1 %");
        let mean = kept.iter().sum::<f64>() / kept.len() as f64;
        // 1 + 4 + 0.05 · 10 = 5.5 ms
        assert!((mean - 5.5).abs() < 0.2, "mean {mean}");
        assert!(kept.iter().all(|&d| d >= 1.0));
    }

    #[test]
    fn proxy_delays_each_direction_by_its_model() {
        let server = UdpSocket::bind("127.0.0.1:0").unwrap();
        let profile = Profile { up: Link::parse("const:30").unwrap(), down: Link::parse("const:10").unwrap() };
        let proxy = Proxy::start("127.0.0.1:0".parse().unwrap(), server.local_addr().unwrap(), profile, 1).unwrap();
        let client = UdpSocket::bind("127.0.0.1:0").unwrap();
        client.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        server.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let start = Instant::now();
        client.send_to(b"ping", proxy.front_addr()).unwrap();
        let mut buf = [0u8; 16];
        let (n, via) = server.recv_from(&mut buf).unwrap();
        let up = start.elapsed();
        assert_eq!(&buf[..n], b"ping");
        server.send_to(b"pong", via).unwrap();
        let (n, from) = client.recv_from(&mut buf).unwrap();
        let total = start.elapsed();
        assert_eq!((&buf[..n], from), (&b"pong"[..], proxy.front_addr()));
        // At least the 30 ms; the upper bound leaves room for a freeze of this project's VMs (up to
        // 2.2 s seen) and still catches a unit slip (30 s).
        assert!(up >= Duration::from_millis(30) && up < Duration::from_millis(2500), "up {up:?}");
        assert!(total - up >= Duration::from_millis(10), "down {:?}", total - up);
        assert_eq!(proxy.counters().up_forwarded.load(Ordering::Relaxed), 1);
        assert_eq!(proxy.counters().down_forwarded.load(Ordering::Relaxed), 1);
        proxy.stop().unwrap();
    }

    #[test]
    fn a_new_port_per_request_is_still_served_past_the_mapping_limit() {
        let server = UdpSocket::bind("127.0.0.1:0").unwrap();
        server.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let profile = Profile { up: Link::parse("const:0").unwrap(), down: Link::parse("const:0").unwrap() };
        let proxy = Proxy::start("127.0.0.1:0".parse().unwrap(), server.local_addr().unwrap(), profile, 1).unwrap();
        let mut buf = [0u8; 16];
        // All kept open, so no port comes back and every request is a new mapping.
        let mut clients = Vec::new();
        for k in 0..(MAX_CLIENTS + 10) as u32 {
            clients.push(UdpSocket::bind("127.0.0.1:0").unwrap());
            let client = clients.last().unwrap();
            client.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
            client.send_to(&k.to_le_bytes(), proxy.front_addr()).unwrap();
            let (n, via) = server.recv_from(&mut buf).unwrap();
            assert_eq!(&buf[..n], k.to_le_bytes());
            server.send_to(&buf[..n], via).unwrap();
            let (n, _) = client.recv_from(&mut buf).unwrap();
            assert_eq!(&buf[..n], k.to_le_bytes(), "request {k}");
        }
        assert_eq!(proxy.counters().clients_evicted.load(Ordering::Relaxed), 10);
        proxy.stop().unwrap();
    }
}
