//! A client in another language: the Python example (grpcio, stubs generated from `proto/`
//! at test time) runs a study end to end against a real server.

use crate::support::*;
use std::path::Path;
use std::process::Command;

#[test]
fn the_python_example_runs_a_study_end_to_end() {
    let (server, _dir) = start_server(&[]);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let output = Command::new("python3")
        .arg(root.join("client/python/example.py"))
        .arg("--server")
        .arg(&server.addr)
        .current_dir(&root)
        .output()
        .expect("run python3 (install client/python/requirements.txt)");
    assert!(
        output.status.success(),
        "python example failed\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}
