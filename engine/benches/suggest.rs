//! Placeholder replaced by the Suggest/refit benchmark once the strategies exist.
fn main() {}
