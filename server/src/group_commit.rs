//! Group commit: one fsync for every write acknowledged in the meantime, across studies.
//!
//! A caller that needs its writes durable takes a ticket (a counter it increments *after*
//! writing) and waits until a flush that started after its ticket has finished. One flusher
//! thread runs those flushes back to back: while one fsync is in progress, every caller that
//! arrives takes a ticket and is covered by the next one. With 64 clients that is one fsync
//! per few dozen acknowledged writes instead of one each, and a caller never waits for more
//! than the flush in progress plus its own.

use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use tokio::sync::watch;

/// Outcome of the newest finished flush: the highest ticket it covered, and its error.
type Flushed = (u64, Option<String>);

#[derive(Default)]
struct Requests {
    /// Tickets handed out.
    issued: u64,
    /// The last handle is gone: flush what is pending, then stop.
    closing: bool,
}

struct Shared {
    requests: Mutex<Requests>,
    wake: Condvar,
    flushed: watch::Sender<Flushed>,
    /// The newest flush's error, changed only when flushes start or stop failing, so a
    /// health watcher wakes on transitions, not on every flush.
    failing: watch::Sender<Option<String>>,
}

/// Hands out tickets and runs the flusher thread. Dropping the last handle stops the thread
/// and waits for it, so the database is closed and can be reopened right away.
#[derive(Clone)]
pub struct GroupCommit {
    shared: Arc<Shared>,
    _thread: Arc<Flusher>,
}

struct Flusher {
    shared: Arc<Shared>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Drop for Flusher {
    fn drop(&mut self) {
        self.shared.requests.lock().unwrap_or_else(|p| p.into_inner()).closing = true;
        self.shared.wake.notify_all();
        if let Some(thread) = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take() {
            let _ = thread.join();
        }
    }
}

/// What the flusher runs: sled's blocking flush, or a stand-in that fails on demand in tests.
pub type FlushFn = Box<dyn FnMut() -> Result<(), String> + Send>;

impl GroupCommit {
    /// Starts the flusher for `db`.
    pub fn start(db: sled::Db) -> std::io::Result<Self> {
        Self::start_with(Box::new(move || db.flush().map(drop).map_err(|err| err.to_string())))
    }

    /// Starts the flusher around `flush`.
    pub fn start_with(flush: FlushFn) -> std::io::Result<Self> {
        let (flushed, _) = watch::channel((0, None));
        let (failing, _) = watch::channel(None);
        let shared = Arc::new(Shared { requests: Mutex::default(), wake: Condvar::new(), flushed, failing });
        let for_thread = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("sled-flusher".into())
            .spawn(move || flusher(&for_thread, flush))?;
        let flusher = Flusher { shared: Arc::clone(&shared), thread: Mutex::new(Some(thread)) };
        Ok(Self { shared, _thread: Arc::new(flusher) })
    }

    /// Waits until every write made before this call is durable.
    pub async fn flush(&self) -> Result<(), String> {
        let ticket = {
            let mut requests = self.shared.requests.lock().unwrap_or_else(|p| p.into_inner());
            requests.issued += 1;
            requests.issued
        };
        let mut receiver = self.shared.flushed.subscribe();
        self.shared.wake.notify_one();
        let outcome = receiver
            .wait_for(|(covered, _)| *covered >= ticket)
            .await
            .map_err(|_| "the store's flusher stopped".to_string())?
            .clone();
        match outcome.1 {
            Some(error) => Err(error),
            None => Ok(()),
        }
    }

    /// The error of the newest finished flush (`None` once a flush succeeds again), updated
    /// only when that changes between failing and not: what the server's health reports.
    pub fn failing(&self) -> watch::Receiver<Option<String>> {
        self.shared.failing.subscribe()
    }
}

fn flusher(shared: &Shared, mut flush: FlushFn) {
    let mut covered = 0;
    loop {
        let target = {
            let mut requests = shared.requests.lock().unwrap_or_else(|p| p.into_inner());
            while requests.issued == covered {
                if requests.closing {
                    return;
                }
                requests = shared.wake.wait(requests).unwrap_or_else(|p| p.into_inner());
            }
            requests.issued
        };
        // Every ticket up to `target` was taken after its writes: this flush covers them.
        let error = flush().err();
        covered = target;
        shared.failing.send_if_modified(|failing| {
            let changed = failing.is_some() != error.is_some();
            if changed {
                failing.clone_from(&error);
            }
            changed
        });
        shared.flushed.send_replace((covered, error));
    }
}
