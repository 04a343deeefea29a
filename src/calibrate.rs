//! `swarm calibrate`: learns the beam-model parameters from readings at known distances.
//!
//! Input: a text file, one reading per line. A line holds either `z` (m) — with `--distance`
//! giving the true range of all readings — or `z z_true`. Empty lines and `#` comments are
//! skipped; a line that does not parse is an error naming the line.

use std::path::Path;

use swarm_sensor_model::{learn, BeamModel, LearnOptions, LearnReport};

/// Why calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A line is not one or two numbers.
    #[error("line {line}: expected `z` or `z z_true`, got {text:?}")]
    Syntax {
        /// Line number (1-based).
        line: usize,
        /// The line.
        text: String,
    },
    /// A single-column line without `--distance`.
    #[error("line {line}: no true range; give --distance or a second column")]
    NoTruth {
        /// Line number (1-based).
        line: usize,
    },
    /// Learning failed.
    #[error(transparent)]
    Learn(#[from] swarm_sensor_model::LearnError),
}

/// Parses readings; `distance` is the true range for single-column lines.
pub fn parse_readings(text: &str, distance: Option<f64>) -> Result<Vec<(f64, f64)>, CalibrateError> {
    let mut out = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        let num = |s: &str| s.parse::<f64>().map_err(|_| CalibrateError::Syntax { line: n + 1, text: raw.to_string() });
        let pair = match fields.as_slice() {
            [z] => (num(z)?, distance.ok_or(CalibrateError::NoTruth { line: n + 1 })?),
            [z, t] => (num(z)?, num(t)?),
            _ => return Err(CalibrateError::Syntax { line: n + 1, text: raw.to_string() }),
        };
        out.push(pair);
    }
    Ok(out)
}

/// Reads `path` and learns the model, starting from `initial`.
pub fn calibrate(path: &Path, distance: Option<f64>, initial: BeamModel) -> Result<LearnReport, CalibrateError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| CalibrateError::Read { path: path.display().to_string(), source })?;
    let readings = parse_readings(&text, distance)?;
    Ok(learn(&readings, initial, LearnOptions::default())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_both_forms_and_reports_bad_lines() {
        let r = parse_readings("# header\n1.01\n0.99 1.0\n\n", Some(1.0)).unwrap();
        assert_eq!(r, vec![(1.01, 1.0), (0.99, 1.0)]);
        assert!(matches!(parse_readings("1.0\nabc\n", Some(1.0)), Err(CalibrateError::Syntax { line: 2, .. })));
        assert!(matches!(parse_readings("1.0\n", None), Err(CalibrateError::NoTruth { line: 1 })));
        assert!(matches!(parse_readings("1 2 3\n", None), Err(CalibrateError::Syntax { line: 1, .. })));
    }
}
