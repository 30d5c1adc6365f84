//! Wall-clock time per push episode over the benchmark domain (a measurement, not a test).
//!
//! `cargo run --release -p robopt-pushworld --example episode_timing`
//!
//! Points come from a Halton sequence over r ∈ [−5, 5]², t_r ∈ [1, 30], θ ∈ [0, 2π], so the
//! mean covers the whole range of durations (10 to 300 push steps plus 100 coasting steps).

use std::hint::black_box;
use std::time::Instant;

use robopt_pushworld::{push3, push4};

/// The i-th element of the van der Corput sequence in `base`, in [0, 1).
fn halton(mut index: u64, base: u64) -> f64 {
    let (mut result, mut fraction) = (0.0, 1.0);
    while index > 0 {
        fraction /= base as f64;
        result += fraction * (index % base) as f64;
        index /= base;
    }
    result
}

fn main() {
    let episodes = 2000_u64;
    let point = |i: u64| {
        let r_x = -5.0 + 10.0 * halton(i + 1, 2);
        let r_y = -5.0 + 10.0 * halton(i + 1, 3);
        let t_r = 1.0 + 29.0 * halton(i + 1, 5);
        let theta = std::f64::consts::TAU * halton(i + 1, 7);
        (r_x, r_y, t_r, theta)
    };

    for name in ["push3", "push4"] {
        let mut steps = 0;
        let mut slowest = 0.0_f64;
        let start = Instant::now();
        for i in 0..episodes {
            let (r_x, r_y, t_r, theta) = point(i);
            let episode_start = Instant::now();
            let episode = if name == "push3" {
                push3(black_box([r_x, r_y, t_r]), [0.0, 0.0])
            } else {
                push4(black_box([r_x, r_y, t_r, theta]), [0.0, 0.0])
            };
            slowest = slowest.max(episode_start.elapsed().as_secs_f64());
            steps += episode.n_steps + 100;
            black_box(episode);
        }
        let total = start.elapsed().as_secs_f64();
        println!(
            "{name}: {episodes} episodes, mean {:.1} µs/episode, slowest {:.1} µs, {:.2} µs/world step",
            1e6 * total / episodes as f64,
            1e6 * slowest,
            1e6 * total / steps as f64
        );
    }
}
