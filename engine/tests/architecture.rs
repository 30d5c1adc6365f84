//! ARCHITECTURE.md's invariants that a manifest can show: the engine does no I/O (no network,
//! storage or async runtime among its dependencies), only the server touches sled and
//! PostgreSQL, and
//! evaluators reach the server only through the client library, and the plain command line
//! is a client (the server it can embed is behind its `lab` feature).

use std::path::Path;

/// The crate names in the `[dependencies]` table of `crate_dir/Cargo.toml` (not dev- or build-).
fn dependencies(crate_dir: &str) -> Vec<String> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(crate_dir).join("Cargo.toml");
    let text = std::fs::read_to_string(&manifest).unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
    let mut in_table = false;
    let mut names = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            in_table = line == "[dependencies]";
            continue;
        }
        if in_table && !line.is_empty() && !line.starts_with('#') {
            let name = line.split(['=', '.', ' ']).next().unwrap_or_default();
            names.push(name.to_string());
        }
    }
    assert!(
        !names.is_empty() || ["pushworld", "rules"].contains(&crate_dir),
        "{crate_dir} lists no dependencies: parse error?"
    );
    names
}

#[test]
fn the_engine_depends_on_no_network_storage_or_runtime_crate() {
    let forbidden = [
        "tonic",
        "prost",
        "prost-types",
        "tokio",
        "sled",
        "tokio-postgres",
        "hyper",
        "tower",
        "robopt-proto",
        "robopt-server",
        "robopt-client",
        "tracing",
    ];
    let engine = dependencies("engine");
    for name in forbidden {
        assert!(!engine.contains(&name.to_string()), "engine depends on {name}: {engine:?}");
    }
}

#[test]
fn only_the_server_depends_on_a_store_and_evaluators_reach_it_through_the_client() {
    for crate_dir in ["engine", "proto", "client", "cli", "benchmarks", "evaluators", "pushworld"] {
        for store in ["sled", "tokio-postgres", "deadpool-postgres"] {
            assert!(
                !dependencies(crate_dir).contains(&store.to_string()),
                "{crate_dir} depends on {store} directly"
            );
        }
    }
    for store in ["sled", "tokio-postgres", "deadpool-postgres"] {
        assert!(dependencies("server").contains(&store.to_string()), "the parser found the server's {store}");
    }
    // The benchmark objectives are pure functions: no runtime, no network, no client.
    let benchmarks = dependencies("benchmarks");
    for name in ["tokio", "tonic", "robopt-client", "robopt-proto", "clap", "indicatif"] {
        assert!(!benchmarks.contains(&name.to_string()), "benchmarks depend on {name}: {benchmarks:?}");
    }
    let evaluators = dependencies("evaluators");
    assert!(!evaluators.contains(&"robopt-server".to_string()), "evaluators link the server: {evaluators:?}");
    assert!(evaluators.contains(&"robopt-client".to_string()));
}

#[test]
fn the_spec_rules_are_one_dependency_free_crate_that_every_checking_layer_uses() {
    assert!(
        dependencies("rules").is_empty(),
        "robopt-rules must stay dependency-free: {:?}",
        dependencies("rules")
    );
    for crate_dir in ["engine", "proto", "server", "client", "evaluators"] {
        assert!(
            dependencies(crate_dir).contains(&"robopt-rules".to_string()),
            "{crate_dir} checks specs without robopt-rules"
        );
    }
}

#[test]
fn the_plain_command_line_is_a_client_and_only_its_lab_feature_embeds_the_server() {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../cli/Cargo.toml");
    let text = std::fs::read_to_string(&manifest).expect("cli manifest");
    let line = |name: &str| {
        text.lines()
            .map(str::trim)
            .find(|l| l.starts_with(&format!("{name} ")) || l.starts_with(&format!("{name}.")))
            .unwrap_or_else(|| panic!("cli lists no {name}"))
            .to_string()
    };
    // `cargo install --path cli` builds no sled and no faer: the server (and with it the
    // engine) is an optional dependency, enabled by `lab` alone.
    for heavy in ["robopt-server", "plotters"] {
        assert!(line(heavy).contains("optional = true"), "{heavy} must be optional: {}", line(heavy));
    }
    let lab = line("lab");
    assert!(lab.contains("dep:robopt-server") && lab.contains("dep:plotters"), "{lab}");
    assert!(!dependencies("cli").contains(&"robopt-engine".to_string()), "the CLI links the engine directly");
    assert!(line("robopt-evaluators").contains("optional = true"), "the worker runtime is the lab's");
}
