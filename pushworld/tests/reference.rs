//! Every sample of the reference files (computed by the original `push_world.py` on pybox2d
//! 2.3.10, kept in `tests/reference/`; docs/design.md §0) against this port: object and
//! hand positions, push-step counts and costs, noise-free and noisy. Then 600 more episodes
//! computed by Box2D 2.3.0's own C++ (`tests/oracle/`), over the domain, the overlapping-start
//! regime and out-of-domain durations.

use robopt_pushworld::{push3, push4, Episode, GOAL};
use serde::Deserialize;

/// Object positions must agree to this (the brief's bound); the aim, and the observed result
/// on linux-gnu, is bit-exactness.
const POSITION_TOLERANCE: f64 = 1e-4;

#[derive(Deserialize)]
struct ReferenceFile {
    goal: [f64; 2],
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct Sample {
    x: Vec<f64>,
    noise: [f64; 2],
    obj_final: [f64; 2],
    obj_final_noisy: [f64; 2],
    hand_final: [f64; 3],
    n_steps: usize,
    f: f64,
    f_noisy: f64,
}

fn load(text: &str) -> ReferenceFile {
    let file: ReferenceFile = serde_json::from_str(text).expect("reference file parses");
    assert_eq!(file.goal, GOAL, "reference goal differs from GOAL");
    assert!(file.samples.len() >= 20, "too few reference samples to mean anything");
    file
}

/// Largest coordinate difference and whether all coordinates are bit-identical.
///
/// The reference positions are `f32` values written in decimal. serde_json's default parser
/// may land one f64 ulp off such a decimal, so each expected value is first rounded to the
/// `f32` it denotes, which recovers it exactly.
fn compare(actual: &[f64], expected: &[f64]) -> (f64, bool) {
    let expected: Vec<f64> = expected.iter().map(|&e| e as f32 as f64).collect();
    let max_delta = actual.iter().zip(&expected).map(|(a, e)| (a - e).abs()).fold(0.0, f64::max);
    let exact = actual.iter().zip(&expected).all(|(a, e)| a.to_bits() == e.to_bits());
    (max_delta, exact)
}

/// Counts compared position vectors, how many were bit-exact, and the largest difference.
struct Tally {
    name: &'static str,
    runs: usize,
    exact: usize,
    max_delta: f64,
}

impl Tally {
    fn record(&mut self, what: &str, x: &[f64], actual: &[f64], expected: &[f64]) {
        let (delta, exact) = compare(actual, expected);
        assert!(
            delta <= POSITION_TOLERANCE,
            "{}: {what} at x = {x:?} is {actual:?}, reference {expected:?} (|Δ| = {delta:e})",
            self.name
        );
        self.runs += 1;
        self.exact += exact as usize;
        self.max_delta = self.max_delta.max(delta);
    }
}

fn check_file(name: &'static str, text: &str, simulate: impl Fn(&[f64], [f64; 2]) -> Episode) -> Tally {
    let file = load(text);
    let mut tally = Tally { name, runs: 0, exact: 0, max_delta: 0.0 };
    for sample in &file.samples {
        let clean = simulate(&sample.x, [0.0, 0.0]);
        tally.record("obj_final", &sample.x, &clean.obj_final, &sample.obj_final);
        assert_eq!(clean.n_steps, sample.n_steps, "{name}: n_steps at x = {:?}", sample.x);
        tally.record("hand_final", &sample.x, &clean.hand_final, &sample.hand_final);
        assert!((clean.distance_to(GOAL) - sample.f).abs() <= 2.0 * POSITION_TOLERANCE);

        let noisy = simulate(&sample.x, sample.noise);
        tally.record("obj_final_noisy", &sample.x, &noisy.obj_final, &sample.obj_final_noisy);
        assert!((noisy.distance_to(GOAL) - sample.f_noisy).abs() <= 2.0 * POSITION_TOLERANCE);
    }
    eprintln!(
        "{name}: {} comparisons (obj_final, obj_final_noisy, hand_final), {} bit-exact, max |Δ| = {:e}",
        tally.runs, tally.exact, tally.max_delta
    );
    tally
}

#[test]
fn push3_matches_every_reference_sample() {
    let tally = check_file("push3", include_str!("reference/push3.json"), |x, noise| {
        push3([x[0], x[1], x[2]], noise)
    });
    // FIXME: if this ever fails while the tolerance test above passes, the port has drifted
    // from bit-exactness (glibc sinf/cosf, or an operation-order change).
    assert_eq!(tally.exact, tally.runs, "push3 is no longer bit-exact");
}

#[test]
fn push4_matches_every_reference_sample() {
    let tally = check_file("push4", include_str!("reference/push4.json"), |x, noise| {
        push4([x[0], x[1], x[2], x[3]], noise)
    });
    assert_eq!(tally.exact, tally.runs, "push4 is no longer bit-exact");
}

/// One line of `box2d_cpp_oracle.txt`: `mode r_x r_y t_r theta n_x n_y` followed by Box2D's
/// `obj_x obj_y hand_x hand_y hand_angle n` (positions as `f32`, n = int(10·t_r)).
struct OracleCase {
    line: String,
    mode: u8,
    inputs: [f64; 6],
    expected: [f32; 5],
    n: i64,
}

fn oracle_cases() -> Vec<OracleCase> {
    include_str!("reference/box2d_cpp_oracle.txt")
        .lines()
        .map(|line| {
            let fields: Vec<&str> = line.split_whitespace().collect();
            assert_eq!(fields.len(), 13, "malformed oracle line {line:?}");
            let number = |i: usize| fields[i].parse::<f64>().expect("oracle input parses");
            let position = |i: usize| fields[i].parse::<f32>().expect("oracle output parses");
            OracleCase {
                line: line.to_owned(),
                mode: fields[0].parse().expect("oracle mode parses"),
                inputs: [number(1), number(2), number(3), number(4), number(5), number(6)],
                expected: [position(7), position(8), position(9), position(10), position(11)],
                n: fields[12].parse().expect("oracle step count parses"),
            }
        })
        .collect()
}

#[test]
fn box2d_cpp_oracle_episodes_are_reproduced_bit_for_bit() {
    let cases = oracle_cases();
    assert!(cases.len() >= 500, "oracle file is too short to mean anything");
    let regimes_covered = [
        cases.iter().any(|c| c.n <= 0),
        cases.iter().any(|c| c.inputs[0].hypot(c.inputs[1]) < 1.3),
        cases.iter().any(|c| c.mode == 3) && cases.iter().any(|c| c.mode == 4),
    ];
    assert_eq!(regimes_covered, [true; 3], "oracle file misses a regime");

    for case in &cases {
        let [r_x, r_y, t_r, theta, n_x, n_y] = case.inputs;
        let episode = match case.mode {
            3 => push3([r_x, r_y, t_r], [n_x, n_y]),
            4 => push4([r_x, r_y, t_r, theta], [n_x, n_y]),
            other => panic!("unknown mode {other} in {:?}", case.line),
        };
        let actual = [
            episode.obj_final[0] as f32,
            episode.obj_final[1] as f32,
            episode.hand_final[0] as f32,
            episode.hand_final[1] as f32,
            episode.hand_final[2] as f32,
        ];
        assert_eq!(
            actual.map(f32::to_bits),
            case.expected.map(f32::to_bits),
            "{:?}: port gives {actual:?}",
            case.line
        );
        // The original's stop test `t == n - 1` never fires for n <= 0, so it then pushes
        // through all max(n + 100, 0) steps.
        let expected_pushes = if case.n >= 1 { case.n } else { (case.n + 100).max(0) };
        assert_eq!(episode.n_steps as i64, expected_pushes, "{:?}", case.line);
    }
}
