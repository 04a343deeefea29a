//! `swarm map`: occupancy maps for the static-map prior, and localising a log in one.

use std::path::PathBuf;

use super::{positive_metres, Outcome};

/// Occupancy maps for the static-map prior (ROS map_server YAML + PGM).
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand)]
enum Action {
    /// Build a map from scans with poses: CARMEN logs (laser poses) or `swarm record`
    /// recordings (vehicle pose ∘ sensor mount of every scan).
    Build {
        /// A CARMEN log (.log, .clf) or a recording (.mcap, or a folder of rotated files); repeatable.
        #[arg(long, required = true)]
        from: Vec<PathBuf>,
        /// The map's YAML file (its PGM image is written beside it).
        #[arg(long)]
        out: PathBuf,
        /// Cell size (m).
        #[arg(long, default_value_t = 0.05, value_parser = positive_metres)]
        resolution: f64,
        /// Re-estimate every scan's pose by matching it against the scans before it, the
        /// recorded poses (a log's odometry) only predicting it: for logs whose poses drift.
        #[arg(long)]
        scan_match: bool,
        /// Write each scan's pose (CSV `scan,x,y,theta,score,matched`) to this file.
        #[arg(long)]
        poses: Option<PathBuf>,
    },
    #[cfg(feature = "tools")]
    /// Localise a CARMEN log on its odometry and scans in a map, as the localise stage does,
    /// and compare every estimate with reference poses (those `build --scan-match --poses`
    /// wrote, the map's own frame).
    Localise {
        /// The CARMEN log (.log, .clf).
        #[arg(long)]
        from: PathBuf,
        /// The map's YAML file.
        #[arg(long)]
        map: PathBuf,
        /// Reference poses (CSV `scan,x,y,theta,…`); the first is the initial pose.
        #[arg(long)]
        reference: PathBuf,
        /// Scans per second (the log states no times).
        #[arg(long, default_value_t = 5.0)]
        rate_hz: f64,
        /// Write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

pub fn run(args: Args) -> Outcome {
    match args.action {
        Action::Build { from, out, resolution, scan_match, poses } => {
            let mapping = scan_match.then(swarm_map::mapping::MappingConfig::default);
            println!("{}", swarm::map_build::build_to(&from, &out, resolution, mapping, poses.as_deref())?);
            Ok(())
        }
        #[cfg(feature = "tools")]
        Action::Localise { from, map, reference, rate_hz, json } => {
            let occupancy = swarm_map::OccupancyMap::load(&map)?;
            let reference = swarm::map_build::read_poses(&reference)?;
            let report = swarm::map_localise::localise_log(&from, &occupancy, &reference, Default::default(), rate_hz)?;
            println!("{report}");
            super::write_json(json.as_deref(), &report)
        }
    }
}
