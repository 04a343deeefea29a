//! Occupancy maps as users have them: ROS `map_server` files (a YAML description beside a PGM
//! image), read, written and built from scans with known poses.
//!
//! The YAML keys are map_server's: `image` (path relative to the YAML file), `resolution` (m per
//! cell), `origin` `[x, y, yaw]` (the pose of the image's lower-left cell in the map frame),
//! `occupied_thresh`, `free_thresh` (probabilities), `negate` (0/1) and optionally `mode`
//! (`trinary`, the default, or `scale`/`raw`, read the trinary way). A pixel value `v` means the
//! occupancy probability `p = (255 − v) / 255` (`v / 255` when `negate = 1`); `p > occupied_thresh`
//! is occupied, `p < free_thresh` free, anything between unknown. Images are binary (`P5`) or
//! plain (`P2`) PGM with a maximum value of at most 255; the image's first row is the map's top.
//! A rotated origin (`yaw ≠ 0`) is refused: map_server ignores it as well.
//!
//! Building ([`MapBuilder`]): every beam of every scan clears the cells it passes and marks the
//! cell it ends in (log-odds, as the verifier's own grid does), over a map that grows to hold
//! every scan. Beams without a return (±∞, NaN) clear nothing: they say nothing sure.
#![deny(missing_docs)]

pub mod mapping;

use std::path::{Path, PathBuf};

use swarm_schemas::{LaserScan, Pose2};

/// What a cell of the map holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Cell {
    /// Seen empty.
    Free,
    /// Seen occupied.
    Occupied,
    /// Never seen, or undecided.
    Unknown,
}

/// An occupancy map in the map frame. Cell `(i, j)` (column, row; row 0 at the bottom, `y =
/// origin_y`) covers `[origin_x + i·res, origin_x + (i+1)·res) × [origin_y + j·res, …)`.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyMap {
    /// Cell size (m).
    pub resolution: f64,
    /// Map-frame x of the lower-left corner of cell (0, 0) (m).
    pub origin_x: f64,
    /// Map-frame y of the lower-left corner of cell (0, 0) (m).
    pub origin_y: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major from the bottom row.
    pub cells: Vec<Cell>,
}

/// Why a map file cannot be read or written; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The YAML is not YAML, or not a mapping.
    #[error("{path}: not a map_server YAML mapping: {why}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
    /// A key is missing or its value is unusable.
    #[error("{path}: `{field}`: {why}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The key.
        field: &'static str,
        /// What is wrong with it.
        why: String,
    },
    /// The image is not a PGM this reader takes.
    #[error("{path}: {why}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// Half the side (cells) of the window whose occupied cells give a wall's direction in
/// [`OccupancyMap::wall_segments`]: 2 (a 5 × 5 window, 25 cm at 5 cm cells) sees a wall's run
/// past a scan's spread of a cell or two, and stays shorter than a rack's depth.
pub const WALL_NEIGHBOURHOOD: usize = 2;

/// Largest side (cells) of a map: 20 000 × 5 cm = 1 km.
pub const MAX_SIDE: usize = 20_000;

impl OccupancyMap {
    /// The cell holding map-frame point `(x, y)`, if inside.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let i = ((x - self.origin_x) / self.resolution).floor();
        let j = ((y - self.origin_y) / self.resolution).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.width && (j as usize) < self.height).then(|| (i as usize, j as usize))
    }

    /// The state at map-frame point `(x, y)`; outside the map: unknown.
    pub fn at(&self, x: f64, y: f64) -> Cell {
        self.cell_of(x, y).map_or(Cell::Unknown, |(i, j)| self.cells[j * self.width + i])
    }

    /// Occupied cells.
    pub fn occupied(&self) -> usize {
        self.cells.iter().filter(|&&c| c == Cell::Occupied).count()
    }

    /// The occupied cells as short wall segments `[x0, y0, x1, y1]` (map frame) for matchers that
    /// take segments (the localiser, the transform's alignment): one per occupied cell, a cell
    /// long, along the wall it belongs to — the principal direction of the occupied cells within
    /// [`WALL_NEIGHBOURHOOD`] cells (a lone cell: along x) — on that band's centre line. A point
    /// then matches the wall's line, not the cell's corner, as a scan-to-map matcher needs.
    ///
    /// A surface on a cell's edge is mapped by the cells on both sides of it
    /// ([`MapBuilder::build`]), so the walls of its two cells lie half a cell before and behind
    /// it and a matcher's points fall between them.
    pub fn wall_segments(&self) -> Vec<[f64; 4]> {
        let (w, h, res) = (self.width as i64, self.height as i64, self.resolution);
        let occupied = |i: i64, j: i64| i >= 0 && j >= 0 && i < w && j < h && self.cells[(j * w + i) as usize] == Cell::Occupied;
        let r = WALL_NEIGHBOURHOOD as i64;
        let mut out = Vec::new();
        for j in 0..h {
            for i in 0..w {
                if !occupied(i, j) {
                    continue;
                }
                let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
                for dj in -r..=r {
                    for di in -r..=r {
                        if occupied(i + di, j + dj) {
                            let (x, y) = (di as f64, dj as f64);
                            (n, sx, sy) = (n + 1.0, sx + x, sy + y);
                            (sxx, syy, sxy) = (sxx + x * x, syy + y * y, sxy + x * y);
                        }
                    }
                }
                let (mx, my) = (sx / n, sy / n);
                let (cxx, cyy, cxy) = (sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my);
                let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
                let (dx, dy) = (0.5 * res * angle.cos(), 0.5 * res * angle.sin());
                // Through the cell's point on the band's centre line (its cells' mean across the
                // wall): a surface is mapped by the cells on both sides of it, and one line in the
                // middle of them is where it is; a line per cell would give a matcher two, half a
                // cell before and behind, to snap to.
                let (nx, ny) = (-angle.sin(), angle.cos());
                let across = -(mx * nx + my * ny) * res;
                let cx = self.origin_x + (i as f64 + 0.5) * res - across * nx;
                let cy = self.origin_y + (j as f64 + 0.5) * res - across * ny;
                out.push([cx - dx, cy - dy, cx + dx, cy + dy]);
            }
        }
        out
    }

    /// Reads a map_server YAML file and the image it names.
    pub fn load(yaml_path: &Path) -> Result<Self, MapError> {
        let path = yaml_path.to_path_buf();
        let text = std::fs::read_to_string(yaml_path).map_err(|source| MapError::Io { path: path.clone(), source })?;
        let docs = yaml_rust2::YamlLoader::load_from_str(&text)
            .map_err(|e| MapError::Yaml { path: path.clone(), why: e.to_string() })?;
        let doc = docs
            .first()
            .filter(|d| d.as_hash().is_some())
            .ok_or_else(|| MapError::Yaml { path: path.clone(), why: "the document is not a mapping of keys".into() })?;
        let field = |field: &'static str, why: String| MapError::Field { path: path.clone(), field, why };
        let number = |key: &'static str| -> Result<Option<f64>, MapError> {
            let v = &doc[key];
            if v.is_badvalue() {
                return Ok(None);
            }
            let x = v
                .as_f64()
                .or_else(|| v.as_i64().map(|i| i as f64))
                .ok_or_else(|| field(key, format!("{v:?} is not a number")))?;
            if !x.is_finite() {
                return Err(field(key, format!("{x} is not finite")));
            }
            Ok(Some(x))
        };
        let image = doc["image"].as_str().ok_or_else(|| field("image", "missing, or not a file name".into()))?;
        let resolution = number("resolution")?.ok_or_else(|| field("resolution", "missing".into()))?;
        if !(resolution > 0.0 && resolution <= 10.0) {
            return Err(field("resolution", format!("{resolution}: must lie in (0, 10] m")));
        }
        let origin = doc["origin"].as_vec().ok_or_else(|| field("origin", "missing, or not a list [x, y, yaw]".into()))?;
        let origin: Vec<f64> = origin.iter().filter_map(|v| v.as_f64().or_else(|| v.as_i64().map(|i| i as f64))).collect();
        if origin.len() != 3 || origin.iter().any(|v| !v.is_finite()) {
            return Err(field("origin", "must be three numbers [x, y, yaw]".into()));
        }
        if origin[2].abs() > 1e-9 {
            return Err(field(
                "origin",
                format!("yaw {}: rotated maps are not supported (map_server ignores yaw too)", origin[2]),
            ));
        }
        let occupied_thresh = number("occupied_thresh")?.unwrap_or(0.65);
        let free_thresh = number("free_thresh")?.unwrap_or(0.196);
        if !(0.0..=1.0).contains(&occupied_thresh) {
            return Err(field("occupied_thresh", format!("{occupied_thresh}: must lie in [0, 1]")));
        }
        if !(0.0..=1.0).contains(&free_thresh) || free_thresh > occupied_thresh {
            return Err(field("free_thresh", format!("{free_thresh}: must lie in [0, occupied_thresh]")));
        }
        let negate = match &doc["negate"] {
            v if v.is_badvalue() => false,
            v => match (v.as_i64(), v.as_bool()) {
                (Some(0), _) | (_, Some(false)) => false,
                (Some(1), _) | (_, Some(true)) => true,
                _ => return Err(field("negate", format!("{v:?}: must be 0 or 1"))),
            },
        };
        if let Some(mode) = doc["mode"].as_str() {
            if !["trinary", "scale", "raw"].contains(&mode) {
                return Err(field("mode", format!("{mode:?}: must be trinary, scale or raw")));
            }
        }
        let image_path = yaml_path.parent().unwrap_or(Path::new(".")).join(image);
        let bytes = std::fs::read(&image_path).map_err(|source| MapError::Io { path: image_path.clone(), source })?;
        let pgm = Pgm::parse(&bytes).map_err(|why| MapError::Image { path: image_path.clone(), why })?;
        let mut cells = vec![Cell::Unknown; pgm.width * pgm.height];
        for (k, &v) in pgm.pixels.iter().enumerate() {
            let (col, row) = (k % pgm.width, k / pgm.width);
            let v = v as f64 * 255.0 / pgm.max as f64;
            let p = if negate { v / 255.0 } else { (255.0 - v) / 255.0 };
            let cell = if p > occupied_thresh {
                Cell::Occupied
            } else if p < free_thresh {
                Cell::Free
            } else {
                Cell::Unknown
            };
            cells[(pgm.height - 1 - row) * pgm.width + col] = cell; // the image's top row is the map's last
        }
        Ok(Self { resolution, origin_x: origin[0], origin_y: origin[1], width: pgm.width, height: pgm.height, cells })
    }

    /// Writes the map as `yaml_path` and a binary PGM beside it (same stem), map_server's
    /// trinary convention: occupied 0, free 254, unknown 205.
    pub fn save(&self, yaml_path: &Path) -> Result<PathBuf, MapError> {
        let image_path = yaml_path.with_extension("pgm");
        let mut bytes = format!("P5\n# swarm map build\n{} {}\n255\n", self.width, self.height).into_bytes();
        for row in (0..self.height).rev() {
            bytes.extend(self.cells[row * self.width..(row + 1) * self.width].iter().map(|c| match c {
                Cell::Occupied => 0u8,
                Cell::Free => 254,
                Cell::Unknown => 205,
            }));
        }
        std::fs::write(&image_path, bytes).map_err(|source| MapError::Io { path: image_path.clone(), source })?;
        let name = image_path.file_name().map_or_else(|| "map.pgm".into(), |n| n.to_string_lossy().into_owned());
        let yaml = format!(
            "image: {name}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n",
            self.resolution, self.origin_x, self.origin_y
        );
        std::fs::write(yaml_path, yaml).map_err(|source| MapError::Io { path: yaml_path.to_path_buf(), source })?;
        Ok(image_path)
    }
}

/// A greyscale netpbm image.
struct Pgm {
    width: usize,
    height: usize,
    max: u32,
    pixels: Vec<u8>,
}

impl Pgm {
    fn parse(bytes: &[u8]) -> Result<Self, String> {
        let mut pos = 0usize;
        // Header tokens: magic, width, height, maxval; `#` starts a comment to the line's end.
        let token = |pos: &mut usize| -> Option<&[u8]> {
            loop {
                while *pos < bytes.len() && bytes[*pos].is_ascii_whitespace() {
                    *pos += 1;
                }
                if *pos < bytes.len() && bytes[*pos] == b'#' {
                    while *pos < bytes.len() && bytes[*pos] != b'\n' {
                        *pos += 1;
                    }
                    continue;
                }
                break;
            }
            let start = *pos;
            while *pos < bytes.len() && !bytes[*pos].is_ascii_whitespace() && bytes[*pos] != b'#' {
                *pos += 1;
            }
            (*pos > start).then(|| &bytes[start..*pos])
        };
        let magic = token(&mut pos).ok_or("empty file, not a PGM")?;
        let binary = match magic {
            b"P5" => true,
            b"P2" => false,
            other => return Err(format!("magic {:?}: not a greyscale PGM (P5 or P2)", String::from_utf8_lossy(other))),
        };
        let number = |what: &str, pos: &mut usize| -> Result<usize, String> {
            let t = token(pos).ok_or(format!("header ends before its {what}"))?;
            std::str::from_utf8(t)
                .ok()
                .and_then(|s| s.parse::<usize>().ok())
                .ok_or(format!("{what} {:?} is not a number", String::from_utf8_lossy(t)))
        };
        let width = number("width", &mut pos)?;
        let height = number("height", &mut pos)?;
        let max = number("maximum value", &mut pos)?;
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(format!("{width} × {height} pixels: each side must lie in 1..={MAX_SIDE}"));
        }
        if max == 0 || max > 255 {
            return Err(format!("maximum value {max}: 16-bit or zero-range images are not supported (1..=255)"));
        }
        let n = width * height;
        let pixels = if binary {
            pos += 1; // exactly one whitespace byte ends the header
            let data = bytes.get(pos..).unwrap_or(&[]);
            if data.len() < n {
                return Err(format!("{} pixel bytes for {width} × {height}: the image is cut", data.len()));
            }
            data[..n].to_vec()
        } else {
            let mut px = Vec::with_capacity(n);
            for k in 0..n {
                let v = number("pixel", &mut pos).map_err(|e| format!("pixel {k}: {e}"))?;
                px.push(v.min(255) as u8);
            }
            px
        };
        if let Some(&v) = pixels.iter().find(|&&v| v as usize > max) {
            return Err(format!("pixel value {v} above the maximum {max}"));
        }
        Ok(Self { width, height, max: max as u32, pixels })
    }
}

/// Builds an occupancy map from scans with known sensor poses.
pub struct MapBuilder {
    resolution: f64,
    /// Every scan kept until [`MapBuilder::build`]: the extent is known only then.
    scans: Vec<(Pose2, LaserScan)>,
}

/// Log-odds per hit and per pass (the verifier's grid values).
const HIT: f32 = 0.85;
const MISS: f32 = -0.4;
/// Beams are traced to at most this range (m): far returns of a real scanner are sparse and
/// their angle error grows with range.
const TRACE_RANGE: f64 = 30.0;

impl MapBuilder {
    /// A builder of cells `resolution` (m) wide.
    pub fn new(resolution: f64) -> Self {
        Self { resolution, scans: Vec::new() }
    }

    /// Adds a scan taken by the vehicle at `vehicle_pose` (map frame, at the first beam), its
    /// sensor at the header's `sensor_mount`. A vehicle moving during the sweep (the header's
    /// twist and the scan's `time_increment`) has each beam placed from its own instant, as the
    /// transform stage places it ([`swarm_transform::Sweep`]).
    pub fn add(&mut self, vehicle_pose: Pose2, scan: &LaserScan) {
        self.scans.push((vehicle_pose, *scan));
    }

    /// Scans added.
    pub fn scans(&self) -> usize {
        self.scans.len()
    }

    /// The sensor's map pose at the first beam and the map-frame end points of the returns.
    pub(crate) fn endpoints<'a>(vehicle_pose: &Pose2, scan: &'a LaserScan) -> (Pose2, impl Iterator<Item = (f64, f64)> + 'a) {
        let (pose, mount) = (*vehicle_pose, scan.header.sensor_mount);
        let sweep = swarm_transform::Sweep::of(scan);
        let ends = scan.ranges.iter().enumerate().filter_map(move |(k, &r)| {
            let r = r as f64;
            let hit = r.is_finite() && r >= scan.range_min as f64 && r < scan.range_max as f64 && r <= TRACE_RANGE;
            if !hit {
                return None;
            }
            let a = scan.beam_angle(k) as f64;
            let (x, y) = mount.apply(r * a.cos(), r * a.sin());
            let (x, y) = if sweep.is_still() { (x, y) } else { sweep.place(k, x, y) };
            Some(pose.apply(x, y))
        });
        (pose.compose(&mount), ends)
    }

    /// Each beam clears the cells it passes up to one cell short of its return and marks the cell
    /// of its return.
    /// The map: cells whose log-odds ended above 0.4 occupied, below −0.8 free (as the verifier
    /// reads its grid), the rest unknown; a 1 m border of unknown around everything seen.
    pub fn build(&self) -> Result<OccupancyMap, String> {
        let res = self.resolution;
        if !(res.is_finite() && res > 0.0) {
            return Err(format!("resolution {res}: must be a positive number"));
        }
        let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (pose, scan) in &self.scans {
            let (sensor, ends) = Self::endpoints(pose, scan);
            for (x, y) in std::iter::once((sensor.x, sensor.y)).chain(ends) {
                lo_x = lo_x.min(x);
                lo_y = lo_y.min(y);
                hi_x = hi_x.max(x);
                hi_y = hi_y.max(y);
            }
        }
        if !(lo_x.is_finite() && lo_y.is_finite() && hi_x.is_finite() && hi_y.is_finite()) {
            return Err("no scan with a finite pose and return".into());
        }
        let (origin_x, origin_y) = (((lo_x - 1.0) / res).floor() * res, ((lo_y - 1.0) / res).floor() * res);
        let width = ((hi_x + 1.0 - origin_x) / res).ceil() as usize;
        let height = ((hi_y + 1.0 - origin_y) / res).ceil() as usize;
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(format!("{width} × {height} cells at {res} m: each side at most {MAX_SIDE}"));
        }
        let mut odds = vec![0f32; width * height];
        let cell = |x: f64, y: f64| (((x - origin_x) / res).floor() as i64, ((y - origin_y) / res).floor() as i64);
        for (pose, scan) in &self.scans {
            let (sensor, ends) = Self::endpoints(pose, scan);
            let (si, sj) = cell(sensor.x, sensor.y);
            for (x, y) in ends {
                // Cleared up to a cell short of the return: a surface on a cell's edge has its
                // returns on both sides of it, and a beam ending just behind it must not clear
                // the cell just before it that its neighbours' returns mark (grazing beams would,
                // leaving the surface mapped half a cell deep, off by its side).
                let (dx, dy) = (x - sensor.x, y - sensor.y);
                let r = dx.hypot(dy).max(1e-9);
                let (ei, ej) = cell(x - res * dx / r, y - res * dy / r);
                // Bresenham from the sensor's cell to the end cell: passed cells clear, the end marks.
                let (di, dj) = ((ei - si).abs(), -(ej - sj).abs());
                let (step_i, step_j) = (if si < ei { 1 } else { -1 }, if sj < ej { 1 } else { -1 });
                let (mut i, mut j, mut err) = (si, sj, di + dj);
                while (i, j) != (ei, ej) {
                    let k = j as usize * width + i as usize;
                    odds[k] = (odds[k] + MISS).max(-4.0);
                    let e2 = 2 * err;
                    if e2 >= dj {
                        err += dj;
                        i += step_i;
                    }
                    if e2 <= di {
                        err += di;
                        j += step_j;
                    }
                }
                let (hi, hj) = cell(x, y);
                let k = hj as usize * width + hi as usize;
                odds[k] = (odds[k] + HIT).min(4.0);
            }
        }
        let cells = odds
            .iter()
            .map(|&l| {
                if l > 0.4 {
                    Cell::Occupied
                } else if l < -0.8 {
                    Cell::Free
                } else {
                    Cell::Unknown
                }
            })
            .collect();
        Ok(OccupancyMap { resolution: res, origin_x, origin_y, width, height, cells })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("swarm-map-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn occupied_cells_become_segments_along_their_wall() {
        // A wall at 45° and a wall along y, 5 cm cells.
        let (w, h) = (60, 60);
        let mut cells = vec![Cell::Free; w * h];
        for k in 5..50 {
            cells[k * w + k] = Cell::Occupied;
            cells[k * w + 55] = Cell::Occupied;
        }
        let map = OccupancyMap { resolution: 0.05, origin_x: 1.0, origin_y: -2.0, width: w, height: h, cells };
        let segments = map.wall_segments();
        assert_eq!(segments.len(), 90);
        let angle = |s: &[f64; 4]| (s[3] - s[1]).atan2(s[2] - s[0]).rem_euclid(std::f64::consts::PI).to_degrees();
        let length = |s: &[f64; 4]| (s[3] - s[1]).hypot(s[2] - s[0]);
        for s in &segments {
            assert!((length(s) - 0.05).abs() < 1e-9);
            let on_diagonal = ((s[0] + s[2]) / 2.0 - 1.0 - ((s[1] + s[3]) / 2.0 + 2.0)).abs() < 1e-9;
            let a = angle(s);
            if on_diagonal {
                assert!((a - 45.0).abs() < 1e-6, "{s:?}: {a}°");
            } else {
                assert!((a - 90.0).abs() < 1e-6, "{s:?}: {a}°");
                assert!(((s[0] + s[2]) / 2.0 - (1.0 + 55.5 * 0.05)).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn a_map_server_map_reads_with_its_conventions() {
        let d = dir("read");
        // 3 × 2 plain PGM: top row occupied, free, unknown; bottom row free ×3.
        std::fs::write(d.join("m.pgm"), "P2\n# comment\n3 2\n255\n0 254 205\n254 254 254\n").unwrap();
        std::fs::write(
            d.join("m.yaml"),
            "image: m.pgm\nresolution: 0.5\norigin: [-1.0, 2, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        )
        .unwrap();
        let m = OccupancyMap::load(&d.join("m.yaml")).unwrap();
        assert_eq!((m.width, m.height, m.resolution, m.origin_x, m.origin_y), (3, 2, 0.5, -1.0, 2.0));
        assert_eq!(m.at(-0.9, 2.6), Cell::Occupied); // top-left pixel: row 1 (top), column 0
        assert_eq!(m.at(-0.4, 2.6), Cell::Free);
        assert_eq!(m.at(0.1, 2.6), Cell::Unknown);
        assert_eq!(m.at(0.1, 2.1), Cell::Free);
        assert_eq!(m.at(5.0, 5.0), Cell::Unknown, "outside");
        // negate: the same image reads the other way round.
        std::fs::write(d.join("n.yaml"), "image: m.pgm\nresolution: 0.5\norigin: [-1.0, 2, 0.0]\nnegate: 1\n").unwrap();
        let n = OccupancyMap::load(&d.join("n.yaml")).unwrap();
        assert_eq!((n.at(-0.9, 2.6), n.at(-0.4, 2.6)), (Cell::Free, Cell::Occupied));
        // Written and read back: the same map (binary PGM).
        m.save(&d.join("copy.yaml")).unwrap();
        assert_eq!(OccupancyMap::load(&d.join("copy.yaml")).unwrap(), m);
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn malformed_map_files_name_the_file_and_the_field() {
        let d = dir("bad");
        std::fs::write(d.join("m.pgm"), "P5\n2 1\n255\n\x00\x00").unwrap();
        let cases: &[(&str, &str)] = &[
            ("resolution: 0.05\norigin: [0, 0, 0]\n", "`image`"),
            ("image: m.pgm\norigin: [0, 0, 0]\n", "`resolution`: missing"),
            ("image: m.pgm\nresolution: 0\norigin: [0, 0, 0]\n", "`resolution`: 0"),
            ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "`resolution`"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0]\n", "`origin`"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0.5]\n", "`origin`: yaw"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n", "`negate`"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 1.5\n", "`occupied_thresh`"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.9\n", "`free_thresh`"),
            ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n", "`mode`"),
            ("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "gone.pgm"),
            ("- a list\n- not a map\n", "not a mapping"),
            ("image: [unclosed\n", "not a map_server YAML"),
        ];
        for (k, (yaml, expect)) in cases.iter().enumerate() {
            let p = d.join(format!("c{k}.yaml"));
            std::fs::write(&p, yaml).unwrap();
            let e = OccupancyMap::load(&p).unwrap_err().to_string();
            assert!(e.contains(expect), "case {k}: {e}");
            assert!(e.contains(".yaml") || e.contains(".pgm"), "case {k} names the file: {e}");
        }
        let images: &[(&[u8], &str)] = &[
            (b"P6\n1 1\n255\n\x00\x00\x00", "not a greyscale PGM"),
            (b"P5\n2 2\n255\n\x00", "cut"),
            (b"P5\n0 2\n255\n", "each side"),
            (b"P5\n1 1\n65535\n\x00\x00", "16-bit"),
            (b"P2\n2 1\n100\n5 200\n", "above the maximum"),
            (b"P2\n2 1\n", "header ends"),
        ];
        for (k, (img, expect)) in images.iter().enumerate() {
            std::fs::write(d.join(format!("i{k}.pgm")), img).unwrap();
            let p = d.join(format!("i{k}.yaml"));
            std::fs::write(&p, format!("image: i{k}.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")).unwrap();
            let e = OccupancyMap::load(&p).unwrap_err().to_string();
            assert!(e.contains(expect) && e.contains(&format!("i{k}.pgm")), "image {k}: {e}");
        }
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_built_map_holds_the_walls_the_scans_saw_and_clears_between() {
        // A sensor at the origin facing +x sees a wall at x = 3.025 m (a cell's centre line).
        let mut scan =
            LaserScan { angle_min: -0.5, angle_increment: 0.01, range_min: 0.05, range_max: 30.0, ..Default::default() };
        for k in 0..101 {
            let a = -0.5 + k as f32 * 0.01;
            scan.ranges.push(3.025 / a.cos()).unwrap();
        }
        let mut b = MapBuilder::new(0.05);
        for _ in 0..3 {
            b.add(Pose2::new(0.0, 0.0, 0.0), &scan);
        }
        let m = b.build().unwrap();
        assert_eq!(m.at(3.025, 0.0), Cell::Occupied);
        assert_eq!(m.at(3.025, 1.0), Cell::Occupied);
        assert_eq!(m.at(1.5, 0.0), Cell::Free);
        assert_eq!(m.at(4.0, 0.0), Cell::Unknown, "behind the wall: never seen");
        assert_eq!(m.at(-0.5, 0.0), Cell::Unknown, "behind the sensor");
        assert!(MapBuilder::new(0.05).build().is_err(), "no scans: no map");
    }
}
