//! What the rh-volume benches share.

use std::time::Instant;

/// Median wall time (ms) of `runs` calls of `f` after `warm_up` untimed ones.
pub fn median_ms<T>(warm_up: usize, runs: usize, mut f: impl FnMut() -> T) -> f64 {
    for _ in 0..warm_up {
        std::hint::black_box(f());
    }
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            std::hint::black_box(f());
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}
