//! Scanner source `file`: reads recorded scans into [`LaserScan`]s.
//!
//! Formats:
//! - **JSON** `{"ranges": [m], "bearings": [rad]}` (kam3k/laser_line_extraction test data): one scan,
//!   equally spaced bearings; a range of 0.0 means "no return" and stays 0.0 (the transform stage
//!   counts it as non-positive).
//! - **CARMEN** log lines `FLASER n r1 … rn x y theta odom_x odom_y odom_theta ipc_timestamp
//!   ipc_hostname logger_timestamp`: 180° front scans; `NaN` ranges are kept as NaN and rejected
//!   downstream. Other message lines (`ODOM`, comments) are skipped.
//!
//! Malformed input is an error naming the line, never a panic or a silently shortened scan.
#![deny(missing_docs)]

use swarm_schemas::{LaserScan, Pose2, MAX_BEAMS};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScanFileError {
    /// Not the JSON scan schema.
    #[error("invalid JSON scan: {0}")]
    Json(String),
    /// A scan has more beams than a [`LaserScan`] holds.
    #[error("line {line}: {beams} beams, at most {MAX_BEAMS} fit")]
    TooManyBeams {
        /// Line (1 for JSON).
        line: usize,
        /// Beams in the record.
        beams: usize,
    },
    /// Bearings not equally spaced or not matching the ranges.
    #[error("line {line}: {reason}")]
    Geometry {
        /// Line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A CARMEN line that does not parse.
    #[error("line {line}: {reason}")]
    Carmen {
        /// Line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonScan {
    ranges: Vec<f64>,
    bearings: Vec<f64>,
}

/// Parses one JSON scan; `range_max` is the scanner's (the format does not carry it).
pub fn parse_json(text: &str, range_max: f32) -> Result<LaserScan, ScanFileError> {
    let raw: JsonScan = serde_json::from_str(text).map_err(|e| ScanFileError::Json(e.to_string()))?;
    if raw.ranges.len() != raw.bearings.len() {
        return Err(ScanFileError::Geometry {
            line: 1,
            reason: format!("{} ranges but {} bearings", raw.ranges.len(), raw.bearings.len()),
        });
    }
    if raw.ranges.len() > MAX_BEAMS {
        return Err(ScanFileError::TooManyBeams { line: 1, beams: raw.ranges.len() });
    }
    if raw.ranges.len() < 2 {
        return Err(ScanFileError::Geometry { line: 1, reason: "fewer than 2 beams".into() });
    }
    let n = raw.bearings.len();
    let increment = (raw.bearings[n - 1] - raw.bearings[0]) / (n - 1) as f64;
    let uneven = raw.bearings.windows(2).any(|w| ((w[1] - w[0]) - increment).abs() > 1e-4);
    if uneven || !increment.is_finite() || increment == 0.0 {
        return Err(ScanFileError::Geometry { line: 1, reason: "bearings are not equally spaced".into() });
    }
    let mut scan = LaserScan {
        angle_min: raw.bearings[0] as f32,
        angle_increment: increment as f32,
        range_min: 0.01,
        range_max,
        ..Default::default()
    };
    for r in raw.ranges {
        // Cannot overflow: checked above.
        let _ = scan.ranges.push(r as f32);
    }
    Ok(scan)
}

/// One CARMEN `FLASER` record.
#[derive(Debug, Clone, PartialEq)]
pub struct CarmenScan {
    /// The scan: beams from −90° to +90°, range_max 81.9 m (SICK LMS in cm mode).
    pub scan: LaserScan,
    /// Laser pose in the log's world frame.
    pub laser_pose: Pose2,
    /// Odometry pose.
    pub odometry: Pose2,
    /// IPC time stamp (s), when present.
    pub timestamp: Option<f64>,
}

/// Parses a CARMEN log: every `FLASER` line becomes a [`CarmenScan`].
pub fn parse_carmen(text: &str) -> Result<Vec<CarmenScan>, ScanFileError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n_line = i + 1;
        let mut fields = line.split_whitespace();
        if fields.next() != Some("FLASER") {
            continue;
        }
        let err = |reason: String| ScanFileError::Carmen { line: n_line, reason };
        let count: usize = fields
            .next()
            .ok_or_else(|| err("missing beam count".into()))?
            .parse()
            .map_err(|_| err("beam count is not a number".into()))?;
        if count > MAX_BEAMS {
            return Err(ScanFileError::TooManyBeams { line: n_line, beams: count });
        }
        if count < 2 {
            return Err(err(format!("{count} beams")));
        }
        let mut scan = LaserScan {
            angle_min: -std::f32::consts::FRAC_PI_2,
            angle_increment: std::f32::consts::PI / (count - 1) as f32,
            range_min: 0.01,
            range_max: 81.9,
            ..Default::default()
        };
        for k in 0..count {
            let f = fields.next().ok_or_else(|| err(format!("only {k} of {count} ranges")))?;
            // "NaN" parses as f32::NAN: kept, and rejected by the transform stage.
            let r: f32 = f.parse().map_err(|_| err(format!("range {k} is not a number: {f:?}")))?;
            let _ = scan.ranges.push(r);
        }
        let mut pose = [0.0f64; 6];
        for (k, slot) in pose.iter_mut().enumerate() {
            let f = fields.next().ok_or_else(|| err(format!("missing pose field {k}")))?;
            *slot = f.parse().map_err(|_| err(format!("pose field {k} is not a number: {f:?}")))?;
        }
        let timestamp = fields.next().and_then(|f| f.parse().ok());
        out.push(CarmenScan {
            scan,
            laser_pose: Pose2::new(pose[0], pose[1], pose[2]),
            odometry: Pose2::new(pose[3], pose[4], pose[5]),
            timestamp,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_numbers() {
        let s = parse_json(r#"{"ranges": [1.0, 0.0, 2.0], "bearings": [-0.1, 0.0, 0.1]}"#, 30.0).unwrap();
        assert_eq!(s.ranges.as_slice(), &[1.0, 0.0, 2.0]);
        assert!((s.angle_increment - 0.1).abs() < 1e-6);
    }

    #[test]
    fn json_errors_are_named() {
        assert!(matches!(parse_json("{", 30.0), Err(ScanFileError::Json(_))));
        assert!(matches!(parse_json(r#"{"ranges": [1.0], "bearings": [0.0, 1.0]}"#, 30.0), Err(ScanFileError::Geometry { .. })));
        assert!(matches!(
            parse_json(r#"{"ranges": [1,1,1], "bearings": [0.0, 0.1, 0.5]}"#, 30.0),
            Err(ScanFileError::Geometry { .. })
        ));
        let big = format!(
            r#"{{"ranges": [{}], "bearings": [{}]}}"#,
            vec!["1.0"; 1200].join(","),
            (0..1200).map(|i| format!("{}", i as f64 * 0.001)).collect::<Vec<_>>().join(",")
        );
        assert_eq!(parse_json(&big, 30.0), Err(ScanFileError::TooManyBeams { line: 1, beams: 1200 }));
    }

    #[test]
    fn carmen_lines_and_errors() {
        let ok = "# comment\nODOM 1 2 3\nFLASER 3 1.0 NaN 2.5 0.1 0.2 0.3 0.1 0.2 0.3 123.5 host 1.0\n";
        let scans = parse_carmen(ok).unwrap();
        assert_eq!(scans.len(), 1);
        assert!(scans[0].scan.ranges[1].is_nan());
        assert_eq!(scans[0].laser_pose, Pose2::new(0.1, 0.2, 0.3));
        assert_eq!(scans[0].timestamp, Some(123.5));
        assert!(matches!(parse_carmen("FLASER 3 1.0 2.0\n"), Err(ScanFileError::Carmen { line: 1, .. })));
        assert!(matches!(parse_carmen("x\nFLASER 2 1.0 abc 0 0 0 0 0 0\n"), Err(ScanFileError::Carmen { line: 2, .. })));
        assert!(matches!(parse_carmen("FLASER 5000\n"), Err(ScanFileError::TooManyBeams { .. })));
    }
}
