//! `swarm install-service`: what a vehicle computer needs to run the runtime as a systemd service —
//! the binary, its configuration (and fleet key), the unit, the README. `--root` stages the files
//! under another directory (as `DESTDIR` does); the unit names the final paths.

use std::path::{Path, PathBuf};

/// The unit template (`@BINDIR@`, `@CONFDIR@`, `@DOCDIR@` filled in on install).
pub const UNIT_TEMPLATE: &str = include_str!("../config/systemd/swarm-vehicle.service");

/// Unit file name.
pub const UNIT_NAME: &str = "swarm-vehicle.service";

/// Options of an install.
#[derive(Debug, Clone)]
pub struct InstallOptions {
    /// Staging root ("/" for the real system).
    pub root: PathBuf,
    /// Vehicle configuration to install; none: keep an existing one, else the built-in default.
    pub config: Option<PathBuf>,
    /// Fleet key to install (mode 0600).
    pub key: Option<PathBuf>,
}

const BINDIR: &str = "/usr/local/bin";
const CONFDIR: &str = "/etc/swarm";
const DOCDIR: &str = "/usr/local/share/doc/swarm";
const UNITDIR: &str = "/etc/systemd/system";

/// The unit with its paths filled in.
pub fn unit_text() -> String {
    UNIT_TEMPLATE.replace("@BINDIR@", BINDIR).replace("@CONFDIR@", CONFDIR).replace("@DOCDIR@", DOCDIR)
}

fn staged(root: &Path, path: &str) -> PathBuf {
    root.join(path.trim_start_matches('/'))
}

fn write(path: &Path, bytes: &[u8], mode: u32) -> Result<(), String> {
    use std::os::unix::fs::PermissionsExt;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let tmp = path.with_extension("swarm-new");
    std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(mode)).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

/// Installs; returns the lines saying what was done and what is left to do.
pub fn install(exe: &Path, o: &InstallOptions) -> Result<Vec<String>, String> {
    let mut done = Vec::new();
    let real = o.root == Path::new("/");
    let binary = std::fs::read(exe).map_err(|e| format!("{}: {e}", exe.display()))?;
    let bin = staged(&o.root, &format!("{BINDIR}/swarm"));
    write(&bin, &binary, 0o755)?;
    done.push(format!("installed {}", bin.display()));
    let conf = staged(&o.root, &format!("{CONFDIR}/vehicle.toml"));
    match &o.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            crate::supervisor::config::VehicleConfig::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            write(&conf, text.as_bytes(), 0o644)?;
            done.push(format!("installed {} (from {})", conf.display(), path.display()));
        }
        None if conf.exists() => done.push(format!("kept {}", conf.display())),
        None => {
            write(&conf, crate::supervisor::config::DEFAULT_VEHICLE_TOML.as_bytes(), 0o644)?;
            done.push(format!("installed {} (the built-in simulated vehicle: edit it)", conf.display()));
        }
    }
    if let Some(key) = &o.key {
        swarm_link::auth::Keyring::from_file(key, 0.0).map_err(|e| e.to_string())?;
        let bytes = std::fs::read(key).map_err(|e| format!("{}: {e}", key.display()))?;
        let target = staged(&o.root, &format!("{CONFDIR}/fleet.key"));
        write(&target, &bytes, 0o600)?;
        done.push(format!("installed {} (mode 0600)", target.display()));
    }
    let unit = staged(&o.root, &format!("{UNITDIR}/{UNIT_NAME}"));
    write(&unit, unit_text().as_bytes(), 0o644)?;
    done.push(format!("installed {}", unit.display()));
    let readme = staged(&o.root, &format!("{DOCDIR}/README.md"));
    write(&readme, include_str!("../README.md").as_bytes(), 0o644)?;
    done.push(format!("installed {}", readme.display()));
    if real {
        let exists = std::process::Command::new("id").arg("swarm").output().is_ok_and(|o| o.status.success());
        if !exists {
            let status = std::process::Command::new("useradd")
                .args(["--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "swarm"])
                .status()
                .map_err(|e| format!("useradd: {e}"))?;
            if !status.success() {
                return Err("useradd swarm failed".into());
            }
            done.push("created the system user swarm".into());
        }
        let _ = std::process::Command::new("chown").args(["-R", "swarm:swarm", CONFDIR]).status();
        done.push(
            "next: systemctl daemon-reload && systemctl enable --now swarm-vehicle; logs: journalctl -u swarm-vehicle".into(),
        );
    } else {
        done.push(format!("staged under {}: the unit names the final paths ({BINDIR}, {CONFDIR})", o.root.display()));
    }
    Ok(done)
}
