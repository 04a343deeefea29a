//! The vehicle-to-vehicle link: every vehicle's own scans go to the fleet over Zenoh, and the
//! scans of the vehicles around it come back into its local iceoryx2 instance as
//! `v<peer>/s<sensor>/scan`, where transform, merge gate and detect take them like any other.
//!
//! - [`wire`]: the frame format (documented byte by byte), encode/decode without allocation.
//! - [`objects`]: the body of an object-list frame (shared tracks).
//! - [`warning`]: the body of a collision-warning frame (for fleet views).
//! - [`auth`]: HMAC-SHA256 tags under the fleet key.
//! - [`replay`]: the per-sender sliding replay window.
//! - [`zone`]: spatial scoping by zone-keyed topics.
//! - [`receiver`]: the checks every arriving frame goes through, counted by reason.
//! - [`config`]: `[link]` and the stage's typed configuration.
//! - the stage process (Zenoh session, inbox, republishing): `swarm_stages::link`.
#![deny(missing_docs)]

pub mod auth;
pub mod config;
pub mod objects;
pub mod receiver;
pub mod replay;
pub mod warning;
pub mod wire;
pub mod zone;

/// Key expression under which vehicle `vehicle` publishes sensor `sensor`'s scans while it
/// stands in `zone`: `swarm/<fleet>/z/<zx>_<zy>/v<vehicle>/s<sensor>/scan`.
pub fn scan_key(fleet: &str, zone: zone::Zone, vehicle: u32, sensor: u32) -> String {
    format!("swarm/{fleet}/z/{zone}/v{vehicle}/s{sensor}/scan")
}

/// Key expression of every scan published in `zone`.
pub fn zone_key(fleet: &str, zone: zone::Zone) -> String {
    format!("swarm/{fleet}/z/{zone}/*/*/scan")
}

/// Key expression under which vehicle `vehicle` publishes its object lists while it stands in
/// `zone`: `swarm/<fleet>/z/<zx>_<zy>/v<vehicle>/objects`.
pub fn objects_key(fleet: &str, zone: zone::Zone, vehicle: u32) -> String {
    format!("swarm/{fleet}/z/{zone}/v{vehicle}/objects")
}

/// Key expression of every object list published in `zone`.
pub fn zone_objects_key(fleet: &str, zone: zone::Zone) -> String {
    format!("swarm/{fleet}/z/{zone}/*/objects")
}

/// Key expression under which vehicle `vehicle` publishes its collision warning while it stands
/// in `zone`: `swarm/<fleet>/z/<zx>_<zy>/v<vehicle>/warning`.
pub fn warning_key(fleet: &str, zone: zone::Zone, vehicle: u32) -> String {
    format!("swarm/{fleet}/z/{zone}/v{vehicle}/warning")
}

/// Key expression of everything a fleet publishes: what a fleet view subscribes to.
pub fn fleet_key(fleet: &str) -> String {
    format!("swarm/{fleet}/**")
}

/// The vehicle a scan key (`…/v<id>/s<sensor>/scan`), object-list key (`…/v<id>/objects`) or
/// warning key (`…/v<id>/warning`) names, if any.
pub fn vehicle_of_key(key: &str) -> Option<u32> {
    let mut parts = key.rsplit('/');
    let vehicle = match parts.next()? {
        "scan" => parts.nth(1)?,
        "objects" | "warning" => parts.next()?,
        _ => return None,
    };
    vehicle.strip_prefix('v')?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_their_vehicle() {
        let z = zone::Zone { x: -1, y: 2 };
        let k = scan_key("hall", z, 12, 0);
        assert_eq!(k, "swarm/hall/z/-1_2/v12/s0/scan");
        assert_eq!(vehicle_of_key(&k), Some(12));
        assert_eq!(vehicle_of_key("swarm/hall/z/0_0/x12/s0/scan"), None);
        assert_eq!(vehicle_of_key("scan"), None);
        assert_eq!(zone_key("hall", z), "swarm/hall/z/-1_2/*/*/scan");
        let o = objects_key("hall", z, 7);
        assert_eq!(o, "swarm/hall/z/-1_2/v7/objects");
        assert_eq!(vehicle_of_key(&o), Some(7));
        assert_eq!(vehicle_of_key("swarm/hall/z/0_0/v7/other"), None);
        assert_eq!(zone_objects_key("hall", z), "swarm/hall/z/-1_2/*/objects");
    }
}
