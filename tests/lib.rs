//! End-to-end tests of robopt live in `e2e/` (one test binary). They start the real
//! `robopt-server` (and worker) executables, so build the binaries first:
//! `cargo build --release --workspace --bins` (scripts/test.sh does).
