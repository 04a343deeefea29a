//! Spatial scoping: the map is cut into square zones of edge `range_m`; a vehicle publishes under
//! the zone it stands in and subscribes to its own zone and the eight around it, which hold every
//! position within `range_m` of any point of its own zone. So a vehicle receives the scans of its
//! neighbours (and of a few vehicles just beyond range, dropped by distance), never the fleet's.

/// A zone index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Zone {
    /// Column (x).
    pub x: i32,
    /// Row (y).
    pub y: i32,
}

impl Zone {
    /// The zone of map position (`x`, `y`) for zone edge `edge_m`. Positions that are not finite
    /// fall into zone (0, 0).
    pub fn of(x: f64, y: f64, edge_m: f64) -> Zone {
        let index = |v: f64| {
            let i = (v / edge_m).floor();
            if i.is_finite() {
                i.clamp(i32::MIN as f64 + 1.0, i32::MAX as f64 - 1.0) as i32
            } else {
                0
            }
        };
        Zone { x: index(x), y: index(y) }
    }

    /// This zone and its eight neighbours.
    pub fn neighbourhood(self) -> [Zone; 9] {
        let mut out = [self; 9];
        let mut i = 0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                out[i] = Zone { x: self.x + dx, y: self.y + dy };
                i += 1;
            }
        }
        out
    }
}

impl std::fmt::Display for Zone {
    /// The key-expression chunk of the zone: `3_-2`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}_{}", self.x, self.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn everything_within_range_is_in_the_neighbourhood() {
        let edge = 14.0;
        let mut x = 0x1234_5678_9ABC_DEF1u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 20_000) as f64 / 100.0 - 100.0
        };
        for _ in 0..10_000 {
            let (ax, ay) = (next(), next());
            let (dx, dy) = (next() / 100.0 * edge, next() / 100.0 * edge);
            if dx.hypot(dy) > edge {
                continue;
            }
            let own = Zone::of(ax, ay, edge);
            assert!(own.neighbourhood().contains(&Zone::of(ax + dx, ay + dy, edge)));
        }
        assert_eq!(Zone::of(-0.1, 0.1, 10.0), Zone { x: -1, y: 0 });
        assert_eq!(Zone::of(f64::NAN, 5.0, 10.0), Zone { x: 0, y: 0 });
        assert_eq!(Zone { x: 3, y: -2 }.to_string(), "3_-2");
    }
}
