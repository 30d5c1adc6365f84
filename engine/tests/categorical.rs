//! Behaviour test: a categorical parameter, one-hot in the model, is optimized for what it
//! is. Three shapes share a continuous parameter x ∈ [0, 1]; the best value overall is shape
//! "b" at x = 0.75 (f = 0), but "b" is the worst shape on average over x (mean 1.17 against
//! 0.65 for "a" and 0.54 for "c"), so a search that judges categories by their typical value
//! picks the wrong one. The default strategy (UBO_BOLTZ, robust preset, no input noise) must
//! recommend "b" near x = 0.75 within 30 evaluations, for every seed. Release-only.

use robopt_engine::config::{AlgorithmSettings, StrategyKind};
use robopt_engine::rng::{stage_rng, Stage};
use robopt_engine::space::{Parameter, ParameterKind, Scale, SearchSpace, UserPoint};
use robopt_engine::strategy::{build_strategy, Dataset, Observation, ProposalContext};

/// The objective, minimized: one quadratic per shape.
fn objective(x: f64, shape: usize) -> f64 {
    match shape {
        0 => 0.3 + 2.0 * (x - 0.2).powi(2),
        1 => 8.0 * (x - 0.75).powi(2),
        _ => 0.5 + 0.5 * (x - 0.5).powi(2),
    }
}

fn space() -> SearchSpace {
    SearchSpace::new(vec![
        Parameter {
            name: "x".into(),
            kind: ParameterKind::Double { min: 0.0, max: 1.0, scale: Scale::Linear },
        },
        Parameter {
            name: "shape".into(),
            kind: ParameterKind::Categorical { values: vec!["a".into(), "b".into(), "c".into()] },
        },
    ])
    .expect("valid space")
}

/// Runs one study of 30 evaluations and returns the recommended (x, shape) and the shapes
/// of every trial.
fn run(seed: u64) -> ((f64, usize), Vec<usize>) {
    let space = space();
    assert_eq!(space.dim(), 4, "x plus three one-hot axes");
    let mut settings = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, space.dim());
    settings.input_noise = space.unit_noise(&[0.0, 0.0]);
    settings.initial_trials = 8;
    settings.seed = seed;
    let strategy = build_strategy(&settings, &space).expect("strategy");
    let mut data = Dataset::default();
    let mut warm = None;
    let mut shapes = Vec::new();
    for trial in 0..30u64 {
        let model =
            strategy.fit(&data, warm.as_ref(), &mut stage_rng(seed, trial, Stage::Fit, 0)).expect("fit");
        warm = model.warm_start();
        let ctx = ProposalContext { next_trial_index: trial, pending: &[] };
        let proposal =
            model.propose(&ctx, 1, &mut stage_rng(seed, trial, Stage::Propose, 0)).expect("propose");
        // As the server stores it: in user units (the index of a value), back to a vertex.
        let user = space.to_user(&proposal[0]);
        let (x, shape) = (user.0[0], user.0[1] as usize);
        shapes.push(shape);
        let unit = space.to_unit(&user);
        assert_eq!(unit.0[1..].iter().sum::<f64>(), 1.0, "one-hot: {unit:?}");
        data.observations.push(Observation { x: unit, y: objective(x, shape), executed: None });
    }
    let model = strategy.fit(&data, warm.as_ref(), &mut stage_rng(seed, 30, Stage::Fit, 0)).expect("fit");
    let best = model.recommend().expect("a recommendation").index;
    let UserPoint(answer) = space.to_user(&data.observations[best].x);
    ((answer[0], answer[1] as usize), shapes)
}

#[test]
fn one_hot_points_round_trip_and_proposals_mean_their_largest_coordinate() {
    let space = space();
    let unit = space.to_unit(&UserPoint(vec![0.25, 2.0]));
    assert_eq!(unit.0, [0.25, 0.0, 0.0, 1.0]);
    assert_eq!(space.to_user(&unit).0, [0.25, 2.0]);
    // A relaxed proposal inside the block reads as its largest coordinate's value.
    let relaxed = robopt_engine::space::UnitPoint(vec![0.5, 0.2, 0.7, 0.4]);
    assert_eq!(space.to_user(&relaxed).0, [0.5, 1.0]);
    let mut points = relaxed.0.clone();
    SearchSpace::snap(&space.categorical_blocks(), space.dim(), &mut points);
    assert_eq!(points, [0.5, 0.0, 1.0, 0.0]);
    assert_eq!(space.unit_noise(&[0.02, 0.5]), [0.02, 0.0, 0.0, 0.0]);
    assert!(space.check_in_bounds(&UserPoint(vec![0.5, 2.0])).is_ok());
    for bad in [3.0, 1.5, -1.0] {
        let err = space.check_in_bounds(&UserPoint(vec![0.5, bad])).unwrap_err();
        assert!(err.contains("one of [\"a\", \"b\", \"c\"]"), "{err}");
    }
}

#[test]
#[cfg_attr(debug_assertions, ignore = "four 30-evaluation optimization runs; run with --release")]
fn the_default_strategy_finds_the_best_category_though_it_is_the_worst_on_average() {
    for seed in 0..4 {
        let ((x, shape), shapes) = run(seed);
        let value = objective(x, shape);
        eprintln!(
            "seed {seed}: recommends shape {shape} at x = {x:.3} (f = {value:.4}); trials' shapes {shapes:?}"
        );
        assert_eq!(shape, 1, "seed {seed}: recommended shape {shape}, trials' shapes {shapes:?}");
        assert!(value < 0.05, "seed {seed}: f = {value} at x = {x}");
        // Every value was tried: the design and the model explore the block.
        for s in 0..3 {
            assert!(shapes.contains(&s), "seed {seed}: shape {s} never tried: {shapes:?}");
        }
    }
}
