//! The link stage's configuration: `[link]` of the vehicle configuration ([`LinkSettings`]) plus
//! what the supervisor knows of the vehicle ([`LinkProcessConfig`]). One type, serialised by the
//! supervisor and deserialised by the stage; [`LinkProcessConfig::validate`] runs in both places,
//! so a bad value is refused when `swarm run` loads the file, naming the key.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// A roster entry: a peer vehicle and its sensors whose scans this vehicle fuses.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Peer {
    /// The peer's vehicle id.
    pub vehicle: u32,
    /// Its sensors (default: sensor 0).
    #[serde(default = "default_sensors")]
    pub sensors: Vec<u32>,
}

fn default_sensors() -> Vec<u32> {
    vec![0]
}

/// Zenoh TLS (optional): with it, listen and connect endpoints use `tls/HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSettings {
    /// CA certificate (PEM) that signed the other vehicles' certificates.
    pub root_ca_certificate: PathBuf,
    /// This vehicle's certificate (PEM).
    pub certificate: PathBuf,
    /// This vehicle's private key (PEM).
    pub private_key: PathBuf,
    /// Require a client certificate from connecting vehicles (mutual TLS).
    #[serde(default = "yes")]
    pub mutual: bool,
}

fn yes() -> bool {
    true
}

/// How the vehicle joins the fleet's Zenoh network.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkMode {
    /// Peer to peer: the vehicle listens and dials the other vehicles (`connect`); no
    /// infrastructure, so nothing to fail but the vehicles themselves.
    #[default]
    Peer,
    /// Infrastructure: a Zenoh client of the routers in `connect` (`swarm router`), tried in
    /// order; when the one in use goes, the session moves to the next that answers. The vehicle
    /// does not listen.
    Client,
}

/// `[link]`: the vehicle-to-vehicle link over Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSettings {
    /// Fleet name: part of every key expression and of every frame (fleet id).
    #[serde(default = "default_fleet")]
    pub fleet: String,
    /// Fleet key file: 64–128 hex digits, mode 0600.
    pub key_file: PathBuf,
    /// A key file may hold several keys with their starts (a key ring, see
    /// `swarm_link::auth::Keyring`): for this long either side of a change both keys are
    /// accepted (s). It covers vehicles whose clock is off (a vehicle without fleet time runs
    /// on its host clock) and the 0.25 s in which each link notices the changed file; longer only
    /// lets an old key live longer.
    #[serde(default = "default_key_overlap_s")]
    pub key_overlap_s: f64,
    /// `peer` (default) or `client` of the routers in `connect`.
    #[serde(default)]
    pub mode: LinkMode,
    /// Zenoh endpoints to listen on, e.g. `tcp/192.168.10.5:7447`, `udp/0.0.0.0:7447`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints of other vehicles to connect to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Zenoh multicast scouting (off: many access points drop multicast; give endpoints).
    #[serde(default)]
    pub multicast_scouting: bool,
    /// The peers whose scans are fused.
    #[serde(default)]
    pub peers: Vec<Peer>,
    /// Scans of vehicles further than this are not received (m); none: the verifier grid's
    /// half-diagonal (the supervisor fills it in).
    #[serde(default)]
    pub range_m: Option<f64>,
    /// A frame whose stamp is further than this from now is dropped as stale (ms).
    #[serde(default = "default_max_age_ms")]
    pub max_age_ms: f64,
    /// Which tracks go to the peers as object lists (`[link.share]`; `swarm_track::share`).
    #[serde(default)]
    pub share: swarm_track::share::ShareConfig,
    /// Zenoh TLS; none: plain TCP/UDP (the frames are authenticated either way).
    #[serde(default)]
    pub tls: Option<TlsSettings>,
}

fn default_fleet() -> String {
    "fleet".into()
}

fn default_key_overlap_s() -> f64 {
    60.0
}

fn default_max_age_ms() -> f64 {
    500.0
}

/// Configuration of the link stage process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkProcessConfig {
    /// This vehicle.
    pub vehicle: u32,
    /// This vehicle's sensors whose scans are sent.
    pub sensors: Vec<u32>,
    /// The link settings, `range_m` filled in.
    pub link: LinkSettings,
}

impl LinkSettings {
    /// The range in force.
    pub fn range(&self) -> f64 {
        self.range_m.unwrap_or(DEFAULT_RANGE_M)
    }

    /// Checks every value; the error names the key.
    pub fn validate(&self, vehicle: u32) -> Result<(), String> {
        let chunk_ok = |s: &str| !s.is_empty() && !s.contains(['/', '*', '$', '?', '#', ' ']);
        if !chunk_ok(&self.fleet) {
            return Err(format!("[link] fleet = {:?}: a non-empty name without / * $ ? # or spaces", self.fleet));
        }
        if let Some(r) = self.range_m {
            if !(r.is_finite() && r > 0.0) {
                return Err(format!("[link] range_m = {r}: must be a positive distance (m)"));
            }
        }
        if !(self.key_overlap_s.is_finite() && self.key_overlap_s >= 0.0) {
            return Err(format!("[link] key_overlap_s = {}: seconds ≥ 0", self.key_overlap_s));
        }
        if !(self.max_age_ms.is_finite() && self.max_age_ms > 0.0) {
            return Err(format!("[link] max_age_ms = {}: must be positive", self.max_age_ms));
        }
        self.share.validate().map_err(|e| format!("[link] {e}"))?;
        for e in self.listen.iter().chain(&self.connect) {
            let Some((proto, addr)) = e.split_once('/') else {
                return Err(format!("[link] endpoint {e:?}: expected PROTO/HOST:PORT, e.g. tcp/10.0.0.5:7447"));
            };
            if !["tcp", "udp", "tls"].contains(&proto) || !addr.contains(':') {
                return Err(format!("[link] endpoint {e:?}: protocol tcp, udp or tls and HOST:PORT"));
            }
            if proto == "tls" && self.tls.is_none() {
                return Err(format!("[link] endpoint {e:?}: a tls endpoint needs [link.tls]"));
            }
        }
        if self.mode == LinkMode::Client {
            if !self.listen.is_empty() {
                return Err("[link] listen: a client of routers (mode = \"client\") does not listen".into());
            }
            if self.connect.is_empty() {
                return Err("[link] connect: mode = \"client\" needs the routers' endpoints".into());
            }
        }
        if self.peers.len() > swarm_schemas::MAX_PEERS {
            return Err(format!("[link] peers: at most {} vehicles", swarm_schemas::MAX_PEERS));
        }
        let mut ids: Vec<u32> = self.peers.iter().map(|p| p.vehicle).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("[link] peers: vehicle {} is listed twice", w[0]));
        }
        if ids.contains(&vehicle) {
            return Err(format!("[link] peers: vehicle {vehicle} is this vehicle"));
        }
        if let Some(p) = self.peers.iter().find(|p| p.sensors.is_empty()) {
            return Err(format!("[link] peers: vehicle {} has no sensors", p.vehicle));
        }
        Ok(())
    }

    /// Every (vehicle, sensor) stream of the roster.
    pub fn streams(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.peers.iter().flat_map(|p| p.sensors.iter().map(move |&s| (p.vehicle, s)))
    }
}

/// Default range: the half-diagonal of the default 20 m verifier grid.
pub const DEFAULT_RANGE_M: f64 = 14.142;

impl LinkProcessConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), String> {
        self.link.validate(self.vehicle)?;
        if self.sensors.is_empty() {
            return Err("link: this vehicle has no sensor to send".into());
        }
        Ok(())
    }

    /// The Zenoh configuration: the mode, the endpoints, scouting as configured.
    pub fn zenoh_json5(&self) -> Vec<(&'static str, String)> {
        let mut out = vec![
            ("mode", if self.link.mode == LinkMode::Client { "\"client\"" } else { "\"peer\"" }.to_string()),
            ("listen/endpoints", endpoint_list(&self.link.listen)),
            ("connect/endpoints", endpoint_list(&self.link.connect)),
            ("scouting/multicast/enabled", self.link.multicast_scouting.to_string()),
            // Peers dialled one at a time with the default 10 s open timeout made discovery take
            // minutes (zenoh#2090). (Zenoh's peer default already keeps dialling a configured
            // endpoint in the background until the vehicle there is up.) A client that loses its
            // router tries the configured ones in order, one at a time: an unplugged one answers
            // nothing and held the next one back for the whole 3 s (measured).
            (
                "transport/unicast/open_timeout",
                if self.link.mode == LinkMode::Client { CLIENT_OPEN_TIMEOUT_MS } else { 3000 }.to_string(),
            ),
        ];
        if self.link.mode == LinkMode::Client {
            // A vehicle starts whether or not a router answers yet, and keeps trying them all
            // (Zenoh's client default gives up at start, and the stage would crash-loop).
            out.push(("connect/timeout_ms", "-1".to_string()));
            out.push(("connect/exit_on_failure", "false".to_string()));
            out.extend(ROUTER_LEASE.map(|(k, v)| (k, v.to_string())));
        }
        if let Some(t) = &self.link.tls {
            let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
            out.push(("transport/link/tls/root_ca_certificate", path(&t.root_ca_certificate)));
            out.push(("transport/link/tls/listen_certificate", path(&t.certificate)));
            out.push(("transport/link/tls/listen_private_key", path(&t.private_key)));
            out.push(("transport/link/tls/connect_certificate", path(&t.certificate)));
            out.push(("transport/link/tls/connect_private_key", path(&t.private_key)));
            out.push(("transport/link/tls/enable_mtls", t.mutual.to_string()));
        }
        out
    }
}

fn endpoint_list(v: &[String]) -> String {
    format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","))
}

/// The Zenoh configuration of a fleet router (`swarm router`): it listens on `listen`, joins the
/// other routers in `connect` (they route between their clients), and does not scout.
pub fn router_zenoh_json5(listen: &[String], connect: &[String]) -> Vec<(&'static str, String)> {
    vec![
        ("mode", "\"router\"".to_string()),
        ("listen/endpoints", endpoint_list(listen)),
        ("connect/endpoints", endpoint_list(connect)),
        ("scouting/multicast/enabled", "false".to_string()),
        ("transport/unicast/open_timeout", "3000".to_string()),
    ]
    .into_iter()
    .chain(ROUTER_LEASE.map(|(k, v)| (k, v.to_string())))
    .collect()
}

/// How long a client waits for a router to open a session (ms): half the [`ROUTER_LEASE`],
/// three round trips of up to 166 ms; a router slower than that would barely hold its lease.
const CLIENT_OPEN_TIMEOUT_MS: u32 = 500;

/// Between a router and its clients, a lease of 1 s (keep-alives every 250 ms) instead of
/// Zenoh's 10 s: a router that dies without closing its connections (power lost, unplugged) is
/// given up within 1 s, so its clients move to the next router within the 2 s the fleet allows.
/// Costs a 250 ms keep-alive per link, nothing beside 25 Hz scans.
const ROUTER_LEASE: [(&str, &str); 2] = [("transport/link/tx/lease", "1000"), ("transport/link/tx/keep_alive", "4")];

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> LinkSettings {
        toml::from_str("key_file = \"/k\"\nlisten = [\"tcp/127.0.0.1:7447\"]\npeers = [{ vehicle = 1 }, { vehicle = 2, sensors = [0, 1] }]\n")
            .unwrap()
    }

    #[test]
    fn defaults_and_round_trip() {
        let s = settings();
        assert_eq!(s.fleet, "fleet");
        assert_eq!(s.max_age_ms, 500.0);
        assert!(!s.multicast_scouting);
        assert_eq!(s.streams().collect::<Vec<_>>(), vec![(1, 0), (2, 0), (2, 1)]);
        let p = LinkProcessConfig { vehicle: 0, sensors: vec![0], link: s };
        p.validate().unwrap();
        let back: LinkProcessConfig = toml::from_str(&toml::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn a_client_gives_a_router_half_its_lease_to_open_and_keeps_trying() {
        let value = |p: &LinkProcessConfig, key: &str| {
            p.zenoh_json5().into_iter().find(|(k, _)| *k == key).map(|(_, v)| v).unwrap_or_default()
        };
        let peer = LinkProcessConfig { vehicle: 0, sensors: vec![0], link: settings() };
        assert_eq!(value(&peer, "transport/unicast/open_timeout"), "3000");
        assert_eq!(value(&peer, "transport/link/tx/lease"), "", "a peer keeps Zenoh's lease");
        let mut link = settings();
        (link.mode, link.listen, link.connect) = (LinkMode::Client, vec![], vec!["tcp/10.0.0.1:7447".into()]);
        let client = LinkProcessConfig { link, ..peer };
        client.validate().unwrap();
        assert_eq!(value(&client, "mode"), "\"client\"");
        assert_eq!(value(&client, "transport/unicast/open_timeout"), "500");
        assert_eq!(value(&client, "transport/link/tx/lease"), "1000");
        assert_eq!(value(&client, "connect/timeout_ms"), "-1");
        let keys: Vec<&str> = client.zenoh_json5().iter().map(|(k, _)| *k).collect();
        assert!(keys.iter().all(|k| keys.iter().filter(|x| *x == k).count() == 1), "each key once: {keys:?}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let check = |f: &dyn Fn(&mut LinkSettings), key: &str| {
            let mut s = settings();
            f(&mut s);
            let e = s.validate(0).unwrap_err();
            assert!(e.contains(key), "{e}");
        };
        check(&|s| s.fleet = "a/b".into(), "fleet");
        check(&|s| s.range_m = Some(0.0), "range_m");
        check(&|s| s.range_m = Some(f64::NAN), "range_m");
        check(&|s| s.max_age_ms = -1.0, "max_age_ms");
        check(&|s| s.key_overlap_s = -1.0, "key_overlap_s");
        check(&|s| s.listen = vec!["127.0.0.1:7447".into()], "endpoint");
        check(&|s| s.connect = vec!["quic/1.2.3.4:1".into()], "endpoint");
        check(&|s| s.connect = vec!["tls/1.2.3.4:1".into()], "tls");
        check(&|s| s.peers.push(Peer { vehicle: 1, sensors: vec![0] }), "twice");
        check(&|s| s.peers.push(Peer { vehicle: 0, sensors: vec![0] }), "this vehicle");
        check(&|s| s.peers[0].sensors.clear(), "no sensors");
        check(&|s| s.mode = LinkMode::Client, "does not listen");
        check(
            &|s| {
                s.mode = LinkMode::Client;
                s.listen.clear();
            },
            "routers' endpoints",
        );
        assert!(toml::from_str::<LinkSettings>("key_file = \"/k\"\nrange = 3.0\n").is_err(), "unknown keys are errors");
    }
}
