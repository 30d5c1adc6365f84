//! Records the git commit the binary is built from (with `-dirty` for uncommitted changes),
//! so every experiment run says which code produced it. Outside a git checkout it is
//! "unknown".

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let output = Command::new("git").args(args).output().ok()?;
    output.status.success().then(|| String::from_utf8_lossy(&output.stdout).trim().to_string())
}

fn main() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|status| !status.is_empty());
    let suffix = if dirty { "-dirty" } else { "" };
    println!("cargo:rustc-env=ROBOPT_BUILD_COMMIT={commit}{suffix}");
    // Rebuild when HEAD moves or the index changes (a commit, a checkout), and when the code
    // of any crate the binary is built from changes (so `-dirty` appears with the first edit).
    if let Some(git_dir) = git(&["rev-parse", "--git-dir"]) {
        println!("cargo:rerun-if-changed={git_dir}/HEAD");
        println!("cargo:rerun-if-changed={git_dir}/index");
    }
    for dir in ["src", "../engine/src", "../server/src", "../client/src", "../evaluators/src", "../proto"] {
        println!("cargo:rerun-if-changed={dir}");
    }
}
