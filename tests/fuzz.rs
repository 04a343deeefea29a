//! Every fuzz target of `swarm::fuzz`, for a bounded number of inputs on stable: random bytes
//! and mutations (bit flips, truncations, insertions, splices) of a valid input. Seeded, so a
//! failing input reproduces; `SWARM_FUZZ_ITERATIONS` sets the count per target (default 5000).
//! Long runs use libFuzzer (docs/hardening.md, "Fuzzing").

use rand::{Rng, SeedableRng};

fn mutate(rng: &mut impl Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..rng.random_range(1..8) {
        match rng.random_range(0..5) {
            0 if !v.is_empty() => {
                let i = rng.random_range(0..v.len());
                v[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !v.is_empty() => v.truncate(rng.random_range(0..v.len())),
            2 => {
                let i = rng.random_range(0..=v.len());
                let n = rng.random_range(1..16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                v.splice(i..i, bytes);
            }
            3 if !v.is_empty() => {
                // Interesting values: 0, 0xFF, and the edges of small integers.
                let i = rng.random_range(0..v.len());
                v[i] = [0u8, 0xFF, 0x7F, 0x80, 1][rng.random_range(0..5)];
            }
            _ if v.len() > 2 => {
                let (a, b) = (rng.random_range(0..v.len()), rng.random_range(0..v.len()));
                let (a, b) = (a.min(b), a.max(b));
                let piece = v[a..b].to_vec();
                let at = rng.random_range(0..=v.len());
                v.splice(at..at, piece);
            }
            _ => {}
        }
    }
    v
}

#[test]
fn every_fuzz_target_survives_random_and_mutated_inputs() {
    let iterations: usize = std::env::var("SWARM_FUZZ_ITERATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(5000);
    for (t, name) in swarm::fuzz::TARGETS.iter().enumerate() {
        let seed = swarm::fuzz::seed(name);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0x5EED_0000 + t as u64);
        let start = std::time::Instant::now();
        assert!(swarm::fuzz::run(name, &seed), "unknown target {name}");
        for k in 0..iterations {
            let input = if seed.is_empty() || k % 3 == 0 {
                let n = rng.random_range(0..2048);
                (0..n).map(|_| rng.random()).collect()
            } else {
                mutate(&mut rng, &seed)
            };
            let caught = std::panic::catch_unwind(|| swarm::fuzz::run(name, &input));
            assert!(caught.is_ok(), "{name}: input {k} panicked: {:02x?}", &input[..input.len().min(256)]);
        }
        eprintln!("{name}: {iterations} inputs in {:.2} s", start.elapsed().as_secs_f64());
    }
}

/// Inputs that once failed a target (libFuzzer finds), kept in `tests/fixtures/fuzz/<target>/`.
#[test]
fn inputs_that_once_failed_stay_fixed() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    let mut n = 0;
    for target in swarm::fuzz::TARGETS {
        let Ok(entries) = std::fs::read_dir(root.join(target)) else { continue };
        for e in entries.flatten() {
            let data = std::fs::read(e.path()).unwrap();
            assert!(swarm::fuzz::run(target, &data), "{target}");
            n += 1;
        }
    }
    assert!(n >= 2, "{n} saved inputs");
}
