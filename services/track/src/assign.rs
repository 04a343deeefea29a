//! Optimal assignment (minimum total cost) of rows to columns of a square cost matrix: the
//! Hungarian method in its shortest-augmenting-path form with potentials (Kuhn 1955, Munkres
//! 1957; O(n³)). Written here rather than taken from `pathfinding` because its `kuhn_munkres`
//! allocates its matrices on every call, and the tracker runs once per scan: this one works in
//! buffers it keeps.

/// A reusable solver for matrices up to the size it has grown to.
#[derive(Debug, Default, Clone)]
pub struct Assignment {
    /// Row potentials (index 0 unused: 1-based, as the method is usually written).
    u: Vec<f64>,
    /// Column potentials.
    v: Vec<f64>,
    /// `row_of[j]`: the row assigned to column `j` (0: none).
    row_of: Vec<usize>,
    /// The column before `j` on the augmenting path.
    way: Vec<usize>,
    min_to: Vec<f64>,
    used: Vec<bool>,
    /// `column_of[i]`: the column assigned to row `i` (0-based), the result.
    column_of: Vec<usize>,
}

impl Assignment {
    /// A solver with room for `n` × `n` matrices (it grows when given larger ones).
    pub fn with_capacity(n: usize) -> Self {
        let mut a = Self::default();
        a.reserve(n);
        a
    }

    fn reserve(&mut self, n: usize) {
        for buffer in [&mut self.u, &mut self.v, &mut self.min_to] {
            buffer.resize(n + 1, 0.0);
        }
        self.row_of.resize(n + 1, 0);
        self.way.resize(n + 1, 0);
        self.used.resize(n + 1, false);
        self.column_of.resize(n, 0);
    }

    /// Solves the `n` × `n` problem whose cost of row `i`, column `j` is `cost(i, j)` (finite);
    /// returns each row's column.
    pub fn solve(&mut self, n: usize, cost: impl Fn(usize, usize) -> f64) -> &[usize] {
        if self.u.len() <= n {
            self.reserve(n);
        }
        self.u[..=n].fill(0.0);
        self.v[..=n].fill(0.0);
        self.row_of[..=n].fill(0);
        self.way[..=n].fill(0);
        for i in 1..=n {
            self.row_of[0] = i;
            let mut j0 = 0;
            self.min_to[..=n].fill(f64::INFINITY);
            self.used[..=n].fill(false);
            loop {
                self.used[j0] = true;
                let i0 = self.row_of[j0];
                let (mut delta, mut j1) = (f64::INFINITY, 0);
                for j in 1..=n {
                    if !self.used[j] {
                        let reduced = cost(i0 - 1, j - 1) - self.u[i0] - self.v[j];
                        if reduced < self.min_to[j] {
                            self.min_to[j] = reduced;
                            self.way[j] = j0;
                        }
                        if self.min_to[j] < delta {
                            delta = self.min_to[j];
                            j1 = j;
                        }
                    }
                }
                for j in 0..=n {
                    if self.used[j] {
                        self.u[self.row_of[j]] += delta;
                        self.v[j] -= delta;
                    } else {
                        self.min_to[j] -= delta;
                    }
                }
                j0 = j1;
                if self.row_of[j0] == 0 {
                    break;
                }
            }
            loop {
                let j1 = self.way[j0];
                self.row_of[j0] = self.row_of[j1];
                j0 = j1;
                if j0 == 0 {
                    break;
                }
            }
        }
        for j in 1..=n {
            if self.row_of[j] > 0 {
                self.column_of[self.row_of[j] - 1] = j - 1;
            }
        }
        &self.column_of[..n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute_force(n: usize, cost: &[f64]) -> f64 {
        fn go(row: usize, n: usize, cost: &[f64], used: &mut Vec<bool>) -> f64 {
            if row == n {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[row * n + j] + go(row + 1, n, cost, used));
                    used[j] = false;
                }
            }
            best
        }
        go(0, n, cost, &mut vec![false; n])
    }

    #[test]
    fn an_empty_problem_has_an_empty_answer_even_from_a_fresh_solver() {
        assert!(Assignment::default().solve(0, |_, _| 0.0).is_empty());
        assert_eq!(Assignment::default().solve(1, |_, _| 3.0), &[0]);
    }

    #[test]
    fn finds_the_cheapest_assignment_of_random_matrices() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut solver = Assignment::default();
        for trial in 0..300 {
            let n = 1 + trial % 7;
            let cost: Vec<f64> = (0..n * n).map(|_| rng.random_range(0.0..10.0f64).floor()).collect();
            let columns = solver.solve(n, |i, j| cost[i * n + j]).to_vec();
            let mut seen = vec![false; n];
            for &c in &columns {
                assert!(!seen[c], "a column twice: {columns:?}");
                seen[c] = true;
            }
            let total: f64 = columns.iter().enumerate().map(|(i, &j)| cost[i * n + j]).sum();
            assert!((total - brute_force(n, &cost)).abs() < 1e-9, "n {n}: {total} vs optimum");
        }
    }
}
