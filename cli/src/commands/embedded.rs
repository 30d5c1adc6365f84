//! An in-process robopt server on a free loopback port with a temporary data directory, for
//! `demo` and `experiment` when no `--server` is given. It is the real server — same gRPC
//! stack, store and model cache — so what they measure is what a deployment does.

use std::time::Duration;

use anyhow::Context;
use robopt_server::ServerConfig;
use robopt_server::Store;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running embedded server; [`EmbeddedServer::stop`] shuts it down and removes its data.
pub struct EmbeddedServer {
    url: String,
    stop: oneshot::Sender<()>,
    task: JoinHandle<anyhow::Result<()>>,
    // Dropped last: the store must be flushed and closed before its directory goes.
    data: tempfile::TempDir,
}

impl EmbeddedServer {
    /// Binds 127.0.0.1:0, opens a store in a fresh temporary directory and starts serving.
    pub async fn start() -> anyhow::Result<EmbeddedServer> {
        let data = tempfile::Builder::new()
            .prefix("robopt-embedded-")
            .tempdir()
            .context("creating a data directory")?;
        let store = Store::open(data.path()).context("opening the embedded server's store")?;
        let listener = TcpListener::bind("127.0.0.1:0").await.context("binding a loopback port")?;
        let address = listener.local_addr().context("reading the bound address")?;
        let (stop, stopped) = oneshot::channel::<()>();
        // Nothing outlives the process, so a short grace period is enough at shutdown.
        let config = ServerConfig { shutdown_grace: Duration::from_secs(1), ..ServerConfig::default() };
        let task = tokio::spawn(robopt_server::serve(
            listener,
            robopt_server::Endpoints::default(),
            store,
            config,
            async move {
                let _ = stopped.await;
            },
        ));
        Ok(EmbeddedServer { url: format!("http://{address}"), stop, task, data })
    }

    /// The URL clients dial.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Where the store lives (removed by [`EmbeddedServer::stop`]).
    pub fn data_dir(&self) -> &std::path::Path {
        self.data.path()
    }

    /// Stops serving, flushes the store and deletes the data directory.
    pub async fn stop(self) -> anyhow::Result<()> {
        let _ = self.stop.send(());
        self.task.await.context("the embedded server task panicked")??;
        drop(self.data);
        Ok(())
    }
}
