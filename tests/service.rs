//! The systemd unit and its install command: staged install, then `systemd-analyze verify` on
//! the unit as installed (pointed at the staged binary), which must say nothing at all.

mod common;

use std::path::Path;
use std::process::Command;

fn verify(unit: &Path) -> (bool, String) {
    let out = Command::new("systemd-analyze").args(["verify", "--man=no"]).arg(unit).output().expect("systemd-analyze runs");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).to_string())
}

#[test]
fn the_installed_unit_verifies_and_a_broken_one_does_not() {
    let root = std::env::temp_dir().join(format!("swarm-install-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_swarm")).args(["install-service", "--root"]).arg(&root).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let unit = std::fs::read_to_string(root.join("etc/systemd/system/swarm-vehicle.service")).unwrap();
    for needed in [
        "Restart=on-failure",
        "AmbientCapabilities=CAP_SYS_NICE",
        "StandardOutput=journal",
        "ExecStart=/usr/local/bin/swarm run --config /etc/swarm/vehicle.toml",
    ] {
        assert!(unit.contains(needed), "unit lacks {needed}");
    }
    assert!(!unit.contains('@'), "unfilled template: {unit}");
    let config = std::fs::read_to_string(root.join("etc/swarm/vehicle.toml")).unwrap();
    swarm::supervisor::config::VehicleConfig::from_toml(&config).unwrap();
    assert!(root.join("usr/local/bin/swarm").exists());
    if Command::new("systemd-analyze").arg("--version").output().is_err() {
        common::skip_unless_required("SWARM_REQUIRE_SYSTEMD", "systemd-analyze is not installed (apt-get install systemd)");
        std::fs::remove_dir_all(&root).unwrap();
        return;
    }
    // Verified as it will run: the ExecStart binary must exist, so point it at the staged one.
    let staged_bin = root.join("usr/local/bin/swarm");
    let check = root.join("swarm-vehicle.service");
    std::fs::write(&check, unit.replace("/usr/local/bin/swarm", &staged_bin.display().to_string())).unwrap();
    let (ok, complaints) = verify(&check);
    assert!(ok && complaints.trim().is_empty(), "systemd-analyze verify: {complaints}");
    std::fs::write(
        &check,
        unit.replace("/usr/local/bin/swarm", &staged_bin.display().to_string())
            .replace("Restart=on-failure", "Restart=sometimes"),
    )
    .unwrap();
    let (_, complaints) = verify(&check);
    assert!(complaints.contains("Restart") || complaints.contains("restart"), "a broken unit must be reported: {complaints:?}");
    std::fs::remove_dir_all(&root).unwrap();
}
