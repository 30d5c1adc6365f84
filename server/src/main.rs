//! `robopt-server`: parses flags, opens the store, binds the sockets and runs the server until
//! SIGINT or SIGTERM. All the logic lives in the library (`robopt_server::flags` and
//! `robopt_server::serve`), so an in-process server is configured exactly like this one.

use clap::Parser;
use robopt_server::flags::ServerFlags;
use std::time::Duration;

/// A fit running on the blocking pool cannot be interrupted; once the store is flushed
/// nothing it would produce is needed, so the process does not wait for it.
const FIT_ABANDON_AFTER: Duration = Duration::from_millis(200);

fn main() -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = runtime.block_on(serve());
    runtime.shutdown_timeout(FIT_ABANDON_AFTER);
    result
}

async fn serve() -> anyhow::Result<()> {
    let flags = ServerFlags::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    if flags.log_json {
        tracing_subscriber::fmt().json().with_env_filter(filter).with_writer(std::io::stderr).init();
    } else {
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    }

    let opened = flags.open().await?;
    let addr = opened.listener.local_addr()?;
    // Tests and scripts read this line to learn the port, then the endpoints' lines, in this
    // order.
    println!("listening on {addr}");
    if let Some(listener) = &opened.endpoints.dashboard {
        println!("dashboard on http://{}/", listener.local_addr()?);
    }
    if let Some(listener) = &opened.endpoints.metrics {
        println!("metrics on http://{}/metrics", listener.local_addr()?);
    }
    tracing::info!(%addr, data_dir = %flags.data_dir.display(), "robopt-server ready");
    opened.serve(robopt_process::shutdown_signal("server")).await
}
