//! The roles over UDP: [`ServerLoop`] answers requests with the fleet clock, [`ClientLoop`]
//! polls a server and feeds the filter. Both block on their socket (kernel receive stamps)
//! until a datagram or the next deadline: no polling.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::client::{Client, Dropped, MAX_DATAGRAM};
use crate::filter::{Estimate, FilterConfig, MinDelayFilter};
use crate::net::{Datagram, StampedSocket};
use crate::server::{Server, ServerCounters, ServerIdentity};
use crate::soft_clock::SoftClock;
use crate::Exchange;

/// The server role on a socket.
pub struct ServerLoop {
    socket: StampedSocket,
    /// Protocol state and counters.
    pub server: Server,
    /// The fleet clock served (the host clock on a real master).
    pub clock: SoftClock,
    buf: Box<[u8; MAX_DATAGRAM + 1]>,
}

impl ServerLoop {
    /// Binds `addr`.
    pub fn bind(addr: SocketAddr, clock: SoftClock, identity: ServerIdentity) -> io::Result<Self> {
        Ok(Self {
            socket: StampedSocket::bind(addr)?,
            server: Server { identity, ..Server::default() },
            clock,
            buf: Box::new([0; MAX_DATAGRAM + 1]),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Waits up to `timeout` for one datagram.
    pub fn receive(&mut self, timeout: Duration) -> io::Result<Option<Datagram>> {
        self.socket.recv(&mut self.buf[..], timeout)
    }

    /// Answers the datagram just received (its bytes are in the buffer) if it is a request.
    pub fn answer(&mut self, d: &Datagram) {
        let len = if d.truncated { usize::MAX } else { d.len };
        let clock = self.clock;
        if let Some(reply) = self.server.reply(&self.buf[..], len, clock.at(d.host_rx_ns), || clock.now()) {
            // A client that vanished is not our failure.
            let _ = self.socket.send_to(&reply, d.from);
        }
    }
}

/// A server running on its own thread (for `swarm clock-eval`, `swarm clock serve` and tests).
pub struct ServerThread {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    counters: Arc<Mutex<ServerCounters>>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

impl ServerThread {
    /// Starts a server on `addr` serving `clock`.
    pub fn start(addr: SocketAddr, clock: SoftClock) -> io::Result<Self> {
        let mut server = ServerLoop::bind(addr, clock, ServerIdentity::default())?;
        let addr = server.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Mutex::new(ServerCounters::default()));
        let (s, c) = (stop.clone(), counters.clone());
        let thread = std::thread::Builder::new().name("ntp-server".into()).spawn(move || {
            loop {
                // Woken by requests; the stop path sends a datagram to wake it.
                let d = server.receive(Duration::from_secs(3600))?;
                if s.load(Ordering::SeqCst) {
                    break;
                }
                if let Some(d) = d {
                    server.answer(&d);
                    *c.lock().unwrap_or_else(|p| p.into_inner()) = server.server.counters;
                }
            }
            Ok(())
        })?;
        Ok(Self { addr, stop, counters, thread: Some(thread) })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Counters so far.
    pub fn counters(&self) -> ServerCounters {
        *self.counters.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stops the thread.
    pub fn stop(mut self) -> io::Result<ServerCounters> {
        self.shutdown()?;
        Ok(self.counters())
    }

    fn shutdown(&mut self) -> io::Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        let Some(t) = self.thread.take() else { return Ok(()) };
        let any: SocketAddr = if self.addr.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse().expect("literal");
        let mut wake = self.addr;
        if wake.ip().is_unspecified() {
            wake.set_ip(if self.addr.is_ipv4() { [127, 0, 0, 1].into() } else { std::net::Ipv6Addr::LOCALHOST.into() });
        }
        UdpSocket::bind(any)?.send_to(&[], wake)?;
        t.join().unwrap_or_else(|_| Err(io::Error::other("server thread panicked")))
    }
}

impl Drop for ServerThread {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// Client settings.
#[derive(Debug, Clone, Copy)]
pub struct ClientConfig {
    /// The server (fleet master or any NTP server).
    pub server: SocketAddr,
    /// Time between requests.
    pub poll_interval: Duration,
    /// Round trips longer than this are absurd.
    pub max_delay: Duration,
    /// The clock being disciplined: the host clock, or a simulated vehicle clock.
    pub local_clock: SoftClock,
    /// Filter parameters.
    pub filter: FilterConfig,
}

/// What one [`ClientLoop::step`] saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClientEvent {
    /// A reply was accepted and fed to the filter; `host_rx_ns` is its arrival on the host clock.
    Sample {
        /// The exchange (local-clock t1/t4).
        exchange: Exchange,
        /// Arrival on the host clock.
        host_rx_ns: i64,
    },
    /// A datagram was dropped.
    Dropped(Dropped),
    /// The deadline passed.
    Timeout,
}

/// The client role on a socket.
pub struct ClientLoop {
    socket: StampedSocket,
    /// Settings.
    pub config: ClientConfig,
    /// Protocol state and counters.
    pub client: Client,
    /// The min-delay filter.
    pub filter: MinDelayFilter,
    next_poll: Instant,
    buf: Box<[u8; MAX_DATAGRAM + 1]>,
}

impl ClientLoop {
    /// Binds an ephemeral port of the server's address family.
    pub fn new(config: ClientConfig) -> io::Result<Self> {
        let any: SocketAddr = if config.server.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse().expect("literal");
        Ok(Self {
            socket: StampedSocket::bind(any)?,
            config,
            client: Client::new(
                crate::soft_clock::host_now_ns() as u64 ^ u64::from(std::process::id()),
                config.max_delay.as_nanos() as i64,
            ),
            filter: MinDelayFilter::new(config.filter),
            next_poll: Instant::now(),
            buf: Box::new([0; MAX_DATAGRAM + 1]),
        })
    }

    /// Sends requests when due and waits for replies until one is handled or `until` passes.
    pub fn step(&mut self, until: Instant) -> io::Result<ClientEvent> {
        loop {
            let now = Instant::now();
            if now >= self.next_poll && !self.client.denied {
                let request = self.client.request(self.config.local_clock.now());
                // A send error (no route yet, server down) is a lost request, counted as such.
                let _ = self.socket.send_to(&request, self.config.server);
                self.next_poll += self.config.poll_interval * self.client.backoff;
                if self.next_poll < now {
                    self.next_poll = now + self.config.poll_interval; // fell behind: do not burst
                }
            }
            let deadline = if self.client.denied { until } else { until.min(self.next_poll) };
            let now = Instant::now();
            if now >= until {
                return Ok(ClientEvent::Timeout);
            }
            let Some(d) = self.socket.recv(&mut self.buf[..], deadline.saturating_duration_since(now))? else { continue };
            if d.from != self.config.server {
                self.client.counters.bogus_origin += 1;
                return Ok(ClientEvent::Dropped(Dropped::BogusOrigin));
            }
            let len = if d.truncated { usize::MAX } else { d.len };
            return Ok(match self.client.on_datagram(&self.buf[..], len, self.config.local_clock.at(d.host_rx_ns)) {
                Ok(exchange) => {
                    self.filter.add(&exchange);
                    ClientEvent::Sample { exchange, host_rx_ns: d.host_rx_ns }
                }
                Err(e) => ClientEvent::Dropped(e),
            });
        }
    }

    /// The filter's estimate now.
    pub fn estimate_now(&self) -> Estimate {
        self.filter.estimate(self.config.local_clock.now())
    }
}
