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
    let store = ["--data-dir".to_string(), data.display().to_string()];
    start_server_with(binary, &store, &[]).map(|(server, url, _)| (server, url))
}

/// Starts `binary` on 127.0.0.1:0 with the store flags `store` (`--data-dir DIR`, or
/// `--database URL`) and `extra` flags; returns it, its URL and, with
/// `--metrics-listen`, its metrics address.
pub fn start_server_with(
    binary: &Path,
    store: &[String],
    extra: &[&str],
) -> Result<(Child, String, Option<String>), BoxError> {
    let mut server = Command::new(binary)
        .args(["--listen", "127.0.0.1:0"])
        .args(store)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let mut stdout = BufReader::new(server.stdout.take().ok_or("no stdout")?);
    let mut line = String::new();
    stdout.read_line(&mut line)?;
    let addr = line.trim().strip_prefix("listening on ").ok_or("bad first line")?.to_string();
    let metrics = if extra.contains(&"--metrics-listen") {
        let mut line = String::new();
        stdout.read_line(&mut line)?;
        let address =
            line.trim().strip_prefix("metrics on http://").and_then(|rest| rest.strip_suffix("/metrics"));
        Some(address.ok_or(format!("expected the metrics line, got {line:?}"))?.to_string())
    } else {
        None
    };
    Ok((server, format!("http://{addr}"), metrics))
}

/// The store flags for `database=URL` if given (PostgreSQL), else a sled directory in `data`.
pub fn store_flags(options: &HashMap<String, String>, data: &Path) -> Vec<String> {
    match options.get("database") {
        Some(url) => vec!["--database".to_string(), url.clone()],
        None => vec!["--data-dir".to_string(), data.display().to_string()],
    }
}

/// Drops robopt's tables from the PostgreSQL database at `url`, so a benchmark starts from
/// an empty store (the servers recreate the schema).
pub async fn empty_database(url: &str) -> Result<(), BoxError> {
    let (client, connection) = tokio_postgres::connect(url, tokio_postgres::NoTls).await?;
    tokio::spawn(connection);
    client
        .batch_execute(
            "DROP TABLE IF EXISTS recommendations, trials, studies, health_probe, robopt_schema; \
             DROP SEQUENCE IF EXISTS study_ids",
        )
        .await?;
    Ok(())
}

/// A server process the benchmarks started: the child, its URL, its metrics address.
pub type Server = (Child, String, Option<String>);

/// Starts `replicas=N` servers (default 1) on the store the options name: `database=URL`
/// (emptied of robopt's tables first; required for N > 1, sled being one process's) or a
/// sled directory in `data`, each with `extra` flags.
pub async fn start_replicas(
    options: &HashMap<String, String>,
    data: &Path,
    extra: &[&str],
) -> Result<Vec<Server>, BoxError> {
    let replicas = options.get("replicas").map_or(Ok(1), |v| v.parse::<usize>())?.max(1);
    if replicas > 1 && !options.contains_key("database") {
        return Err("replicas=N needs database=postgres://… (sled is one process's)".into());
    }
    if let Some(url) = options.get("database") {
        empty_database(url).await?;
    }
    let binary = server_binary(options)?;
    (0..replicas).map(|_| start_server_with(&binary, &store_flags(options, data), extra)).collect()
}

/// CPU seconds (user + system) process `pid` has used, from /proc (Linux).
pub fn cpu_seconds(pid: u32) -> Result<f64, BoxError> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces, so split after its ')').
    let fields: Vec<&str> = stat.rsplit_once(')').ok_or("bad /proc stat")?.1.split_whitespace().collect();
    let ticks: f64 = fields
        .get(11..13)
        .ok_or("short /proc stat")?
        .iter()
        .map(|f| f.parse::<f64>())
        .sum::<Result<_, _>>()?;
    // USER_HZ is 100 on every Linux this runs on.
    Ok(ticks / 100.0)
}

/// A counter's value (summed over its labels) from a Prometheus text page.
pub fn metric_total(page: &str, name: &str) -> f64 {
    page.lines()
        .filter(|line| line.starts_with(name) && line[name.len()..].starts_with(['{', ' ']))
        .filter_map(|line| line.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// The text of `http://addr/metrics`.
pub fn scrape(addr: &str) -> Result<String, BoxError> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr)?;
    write!(stream, "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")?;
    let mut response = String::new();
    stream.read_to_string(&mut response)?;
    Ok(response.split_once("\r\n\r\n").map(|(_, body)| body.to_string()).unwrap_or_default())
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

/// The first primes: the Halton bases, one per dimension.
pub const HALTON_BASES: [u64; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// Point `index` of the `dim`-D Halton sequence (the first `dim` primes as bases; at most
/// [`HALTON_BASES`]`.len()` dimensions).
pub fn halton(index: u64, dim: usize) -> Vec<f64> {
    HALTON_BASES[..dim]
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

/// A smooth, multimodal objective on the unit cube for the model benchmarks.
pub fn objective(x: &[f64]) -> f64 {
    x.iter().enumerate().map(|(i, v)| (v - 0.3).powi(2) + 0.1 * (7.0 * v + i as f64).sin()).sum()
}

/// `x` as the parameter map of a [`unit_cube`] study.
pub fn parameters(x: &[f64]) -> HashMap<String, f64> {
    x.iter().enumerate().map(|(i, v)| (format!("x{i}"), *v)).collect()
}

/// The percentile `p` of sorted values.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}
