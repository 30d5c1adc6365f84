//! Every native evaluator against the values its original code computed
//! (`tests/reference/*.json`; docs/design.md §0), through the
//! public registry, so a registered name is checked end to end.

use robopt_benchmarks::get;
use robopt_benchmarks::rover::Rover;
use serde_json::Value;

/// One reference file: its samples as JSON objects.
fn samples(file: &str) -> Vec<Value> {
    let path = format!("{}/tests/reference/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: Value = serde_json::from_str(&text).unwrap();
    let samples = json["samples"].as_array().unwrap().clone();
    assert!(!samples.is_empty(), "{file} has no samples: nothing would be tested");
    samples
}

/// A JSON array of numbers.
fn numbers(value: &Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
}

/// Largest |Δf| between the evaluator and the file's `key` over all samples, asserting each
/// is within `tolerance`.
fn check_rover(name: &str, file: &str, key: &str, tolerance: f64) {
    let evaluator = get(name).unwrap();
    let rover = match name {
        "rover4" => Rover::rover4(),
        "rover4default" => Rover::rover4default(),
        _ => Rover::rover60(),
    }
    .unwrap();
    let mut worst: f64 = 0.0;
    for (index, sample) in samples(file).iter().enumerate() {
        let x = numbers(&sample["x"]);
        let got = if key == "f" {
            evaluator.evaluate(&x).unwrap()
        } else {
            rover.evaluate_with_jitter(&x, &numbers(&sample["jitter"])).unwrap()
        };
        let expected = sample[key].as_f64().unwrap();
        assert!(
            (got - expected).abs() <= tolerance,
            "{name} sample {index} {key}: got {got}, reference {expected}"
        );
        worst = worst.max((got - expected).abs());
    }
    eprintln!("{name} {key}: max |Δf| = {worst:e}");
}

#[test]
fn rover4_matches_every_reference_sample() {
    check_rover("rover4", "rover4.json", "f", 1e-9);
}

#[test]
fn rover4_with_the_recorded_jitter_matches_f_jitter() {
    check_rover("rover4", "rover4.json", "f_jitter", 1e-9);
}

#[test]
fn rover4default_matches_every_reference_sample() {
    check_rover("rover4default", "rover4default.json", "f", 1e-9);
    check_rover("rover4default", "rover4default.json", "f_jitter", 1e-9);
}

#[test]
fn rover60_matches_every_reference_sample() {
    check_rover("rover60", "rover60.json", "f", 1e-9);
    check_rover("rover60", "rover60.json", "f_jitter", 1e-9);
}

#[test]
fn rover60_reward_is_five_minus_the_reference_cost() {
    let evaluator = get("rover60").unwrap();
    for sample in samples("rover60.json") {
        let reward = evaluator.evaluate(&numbers(&sample["x"])).unwrap();
        assert!((5.0 - reward - sample["cost"].as_f64().unwrap()).abs() <= 1e-9);
    }
}

#[test]
fn rover_knots_match_the_reference_fits() {
    for (name, file) in [("rover4", "rover4.json"), ("rover4default", "rover4default.json")] {
        let rover = if name == "rover4" { Rover::rover4() } else { Rover::rover4default() }.unwrap();
        for sample in samples(file) {
            let x = numbers(&sample["x"]);
            let spline = rover.trajectory(&[[x[0], x[1]], [x[2], x[3]]]);
            let knots = numbers(&sample["knots"]);
            assert_eq!(spline.knots.len(), knots.len());
            for (got, expected) in spline.knots.iter().zip(&knots) {
                assert!((got - expected).abs() <= 1e-15, "{name}: knots {:?} vs {knots:?}", spline.knots);
            }
        }
    }
    let rover = Rover::rover60().unwrap();
    for sample in samples("rover60.json") {
        let x = numbers(&sample["x"]);
        let points: Vec<[f64; 2]> =
            x.chunks(2).map(|p| [p[0] * (1.1 - (-0.1)) + (-0.1), p[1] * (1.1 - (-0.1)) + (-0.1)]).collect();
        assert_eq!(rover.trajectory(&points).knots.len() as u64, sample["n_knots"].as_u64().unwrap());
    }
}

/// The push wiring (not the physics, which `robopt-pushworld` tests): the first samples'
/// noise-free and noisy values, through the registry and with explicit noise.
#[test]
fn push_evaluators_are_wired_to_the_simulation_and_the_goal() {
    use robopt_benchmarks::push::Push;
    for (name, file, push) in [("push3", "push3.json", Push::push3()), ("push4", "push4.json", Push::push4())]
    {
        let evaluator = get(name).unwrap();
        for sample in samples(file).iter().take(3) {
            let x = numbers(&sample["x"]);
            let f = evaluator.evaluate(&x).unwrap();
            assert!((f - sample["f"].as_f64().unwrap()).abs() <= 1e-9, "{name}: {f} vs {}", sample["f"]);
            let noise = numbers(&sample["noise"]);
            let f_noisy = push.evaluate_with_velocity_noise(&x, [noise[0], noise[1]]).unwrap();
            assert!((f_noisy - sample["f_noisy"].as_f64().unwrap()).abs() <= 1e-9, "{name} noisy: {f_noisy}");
            // The value is the distance of the simulated object to the RA-L goal (4, 1.5).
            let object = numbers(&sample["obj_final"]);
            assert!((f - (4.0 - object[0]).hypot(1.5 - object[1])).abs() <= 1e-9);
        }
    }
}

/// The seeded noisy mode draws N(0, 0.1²) velocity noise: reproducible for a seed, different
/// from the noise-free value, and close to it on average.
#[test]
fn push_noisy_mode_is_seeded_and_centred_on_the_noise_free_value() {
    use rand::SeedableRng;
    let push = get("push3").unwrap();
    assert!(push.is_stochastic());
    let x = [-3.0, 2.0, 12.0];
    let clean = push.evaluate(&x).unwrap();
    let draw = |seed| push.evaluate_noisy(&x, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed)).unwrap();
    assert_eq!(draw(5), draw(5));
    let noisy: Vec<f64> = (0..40).map(draw).collect();
    assert!(noisy.iter().any(|&v| v != clean));
    let mean = noisy.iter().sum::<f64>() / noisy.len() as f64;
    assert!((mean - clean).abs() < 0.5, "mean {mean} vs noise-free {clean}");
}
