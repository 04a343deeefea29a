//! Total-least-squares line fit (orthogonal regression) of scan points.

use swarm_schemas::{LineSegment, Point2, ScanPoint};

/// A line in normal form: points `p` with `n·p = c`, `n` a unit normal; plus fit quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// Centroid of the points.
    pub centroid: (f64, f64),
    /// Unit direction of the line.
    pub direction: (f64, f64),
    /// Root mean square orthogonal distance (m).
    pub rms: f64,
}

impl LineFit {
    /// Orthogonal distance of `p` to the line.
    pub fn distance(&self, p: Point2) -> f64 {
        let (dx, dy) = (p.x as f64 - self.centroid.0, p.y as f64 - self.centroid.1);
        (dx * self.direction.1 - dy * self.direction.0).abs()
    }

    /// Projection of `p` onto the line.
    pub fn project(&self, p: Point2) -> Point2 {
        let (dx, dy) = (p.x as f64 - self.centroid.0, p.y as f64 - self.centroid.1);
        let t = dx * self.direction.0 + dy * self.direction.1;
        Point2::new((self.centroid.0 + t * self.direction.0) as f32, (self.centroid.1 + t * self.direction.1) as f32)
    }

    /// The segment of this line between the projections of `first` and `last`.
    pub fn segment(&self, first: Point2, last: Point2, a: usize, b: usize, segment: u16) -> LineSegment {
        LineSegment {
            start: self.project(first),
            end: self.project(last),
            first_point: a as u16,
            last_point: b as u16,
            segment,
            reserved: 0,
            rms: self.rms as f32,
        }
    }
}

/// Fits a line to `points` minimising orthogonal distances (principal axis of the scatter).
pub fn fit_line(points: &[ScanPoint]) -> LineFit {
    let n = points.len().max(1) as f64;
    let (mut sx, mut sy) = (0.0, 0.0);
    for p in points {
        sx += p.position.x as f64;
        sy += p.position.y as f64;
    }
    let (cx, cy) = (sx / n, sy / n);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.position.x as f64 - cx, p.position.y as f64 - cy);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let direction = (angle.cos(), angle.sin());
    // Smallest eigenvalue of the scatter matrix = sum of squared orthogonal distances.
    let mean = 0.5 * (sxx + syy);
    let spread = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    let rms = ((mean - spread).max(0.0) / n).sqrt();
    LineFit { centroid: (cx, cy), direction, rms }
}
