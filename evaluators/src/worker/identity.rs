//! Worker ids: `host/slot` by default — stable across a restart of the same worker, so the
//! server's affinity hands a restarted worker the trial it held — and a person reading a
//! trial list can find the machine that ran it. Two worker processes for one study on one
//! host must be told apart with `--worker-id` (otherwise they share their slots' leases).

/// The server accepts worker ids of at most this many bytes.
pub const MAX_WORKER_ID_BYTES: usize = 256;

/// `host`: the default prefix of this process's worker ids (no pid: a restarted worker must
/// get the same ids back).
pub fn default_prefix() -> String {
    hostname()
}

/// The id of pull loop `slot`: `prefix/slot`.
pub fn worker_id(prefix: &str, slot: usize) -> String {
    format!("{prefix}/{slot}")
}

/// Checks a prefix chosen by the user: non-empty, and short enough that every slot's id fits
/// the server's limit.
pub fn check_prefix(prefix: &str, concurrency: usize) -> Result<(), String> {
    if prefix.trim().is_empty() {
        return Err("the worker id prefix is empty".to_string());
    }
    let longest = worker_id(prefix, concurrency.saturating_sub(1));
    if longest.len() > MAX_WORKER_ID_BYTES {
        return Err(format!(
            "worker id {longest:?} is {} bytes; the server accepts at most {MAX_WORKER_ID_BYTES}",
            longest.len()
        ));
    }
    Ok(())
}

/// This machine's host name: the kernel's (Linux), else `$HOSTNAME`/`$COMPUTERNAME`, else
/// `localhost`. Read without a dependency; only used to label workers.
fn hostname() -> String {
    let from_kernel = std::fs::read_to_string("/proc/sys/kernel/hostname").ok();
    let from_env = || std::env::var("HOSTNAME").or_else(|_| std::env::var("COMPUTERNAME")).ok();
    from_kernel
        .or_else(from_env)
        .map(|name| name.trim().to_string())
        .filter(|name| !name.is_empty())
        .unwrap_or_else(|| "localhost".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_ids_are_host_slot_stable_and_distinct_per_slot() {
        let prefix = default_prefix();
        assert!(!prefix.is_empty() && !prefix.contains(&std::process::id().to_string()), "{prefix}");
        assert_eq!(default_prefix(), prefix, "the same process, or its restart, gets the same ids");
        assert_eq!(worker_id(&prefix, 3), format!("{prefix}/3"));
        assert_ne!(worker_id(&prefix, 0), worker_id(&prefix, 1));
    }

    #[test]
    fn prefixes_are_checked_against_the_servers_limit() {
        assert!(check_prefix("lab-robot-2", 4).is_ok());
        assert!(check_prefix("  ", 1).is_err());
        let long = "p".repeat(MAX_WORKER_ID_BYTES - 2);
        assert!(check_prefix(&long, 10).is_ok(), "p…p/9 is exactly 256 bytes");
        assert!(check_prefix(&long, 11).unwrap_err().contains("at most 256"));
    }
}
