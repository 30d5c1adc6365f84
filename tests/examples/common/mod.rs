//! What the service benchmarks share: a real `robopt-server` process on an ephemeral port,
//! `key=value` arguments, unit-cube studies and a space-filling design.

// Each example uses a different subset.
#![allow(dead_code)]

use robopt_proto::v1 as pb;
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

pub type BoxError = Box<dyn std::error::Error>;

/// `key=value` command-line arguments.
pub fn options() -> Result<HashMap<String, String>, BoxError> {
    let mut options = HashMap::new();
    for arg in std::env::args().skip(1) {
        let (key, value) = arg.split_once('=').ok_or(format!("expected key=value, got {arg:?}"))?;
        options.insert(key.to_string(), value.to_string());
    }
    Ok(options)
}

/// `server=PATH` if given, else the `robopt-server` built beside this example.
pub fn server_binary(options: &HashMap<String, String>) -> Result<PathBuf, BoxError> {
    let exe = std::env::current_exe()?;
    let bin_dir = exe.parent().and_then(|p| p.parent()).ok_or("no target dir")?;
    Ok(options.get("server").map_or_else(|| bin_dir.join("robopt-server"), PathBuf::from))
}

/// Starts `binary` on 127.0.0.1:0 with its store in `data`; returns it and its URL.
pub fn start_server(binary: &Path, data: &Path) -> Result<(Child, String), BoxError> {
    let mut server = Command::new(binary)
        .args(["--listen", "127.0.0.1:0", "--data-dir"])
        .arg(data)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let mut line = String::new();
    BufReader::new(server.stdout.take().ok_or("no stdout")?).read_line(&mut line)?;
    let addr = line.trim().strip_prefix("listening on ").ok_or("bad first line")?.to_string();
    Ok((server, format!("http://{addr}")))
}

/// Parameters x0 … x{dim−1}, each in [0, 1].
pub fn unit_cube(dim: usize) -> Vec<pb::ParameterSpec> {
    (0..dim)
        .map(|i| pb::ParameterSpec {
            name: format!("x{i}"),
            kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange { min: 0.0, max: 1.0, scale: 1 })),
        })
        .collect()
}

/// Point `index` of the 4-D Halton sequence (bases 2, 3, 5, 7).
pub fn halton(index: u64) -> Vec<f64> {
    [2u64, 3, 5, 7]
        .iter()
        .map(|&base| {
            let (mut i, mut f, mut r) = (index + 1, 1.0, 0.0);
            while i > 0 {
                f /= base as f64;
                r += f * (i % base) as f64;
                i /= base;
            }
            r
        })
        .collect()
}

/// The percentile `p` of sorted values.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}
