//! Test support for the PostgreSQL backend, shared by this crate's tests and the end-to-end
//! suite: a fresh, empty database per test on the server `ROBOPT_TEST_POSTGRES` names.
//!
//! `scripts/test.sh` starts a throwaway cluster and sets the variable. Without it a test
//! that needs PostgreSQL is skipped with a message — except under CI (`CI` set), where a
//! missing database is a failure, so the backend can never go untested unnoticed.

use std::sync::atomic::{AtomicU64, Ordering};

/// The environment variable naming a PostgreSQL server (a URL whose user may create
/// databases) for the tests.
pub const TEST_POSTGRES_VAR: &str = "ROBOPT_TEST_POSTGRES";

/// The test server's URL, or `None` (after saying so on stderr) when the variable is unset
/// outside CI. Panics under CI without it.
pub fn test_postgres(test: &str) -> Option<String> {
    match std::env::var(TEST_POSTGRES_VAR) {
        Ok(url) if !url.is_empty() => Some(url),
        _ if std::env::var_os("CI").is_some() => {
            panic!("{test}: CI must test the PostgreSQL backend: set {TEST_POSTGRES_VAR} (scripts/test.sh starts a cluster)")
        }
        _ => {
            eprintln!(
                "{test}: SKIPPED, no PostgreSQL: set {TEST_POSTGRES_VAR}=postgres://user@host:port/db \
                 or run scripts/test.sh, which starts one"
            );
            None
        }
    }
}

/// The environment variable naming the directory of the test server's TLS material
/// (`ca.pem`, the CA of its certificate for `localhost`; `other-ca.pem`, an unrelated CA).
pub const TEST_POSTGRES_TLS_VAR: &str = "ROBOPT_TEST_POSTGRES_TLS";

/// That directory, or `None` (after saying so) outside CI; panics under CI without it.
pub fn test_postgres_tls(test: &str) -> Option<std::path::PathBuf> {
    match std::env::var(TEST_POSTGRES_TLS_VAR) {
        Ok(dir) if !dir.is_empty() => Some(dir.into()),
        _ if std::env::var_os("CI").is_some() => {
            panic!(
                "{test}: CI must test TLS to PostgreSQL: set {TEST_POSTGRES_TLS_VAR} (scripts/test.sh does)"
            )
        }
        _ => {
            eprintln!(
                "{test}: SKIPPED, no TLS test server: set {TEST_POSTGRES_TLS_VAR} or run scripts/test.sh"
            );
            None
        }
    }
}

/// Creates an empty database on the server at `admin_url` and returns its URL. Names are
/// `robopt_test_<pid>_<n>`, unique per process and call.
pub async fn fresh_database(admin_url: &str) -> Result<String, tokio_postgres::Error> {
    static CREATED: AtomicU64 = AtomicU64::new(0);
    let (client, connection) = tokio_postgres::connect(admin_url, tokio_postgres::NoTls).await?;
    let connection = tokio::spawn(connection);
    let name = format!("robopt_test_{}_{}", std::process::id(), CREATED.fetch_add(1, Ordering::Relaxed));
    client.batch_execute(&format!("CREATE DATABASE {name}")).await?;
    drop(client);
    let _ = connection.await;
    Ok(with_database(admin_url, &name))
}

/// `url` with its database replaced by `name` (URL form: `postgres://…/db[?params]`).
fn with_database(url: &str, name: &str) -> String {
    let (base, params) = match url.split_once('?') {
        Some((base, params)) => (base, format!("?{params}")),
        None => (url, String::new()),
    };
    let authority_end = base.find("://").map_or(0, |i| i + 3);
    let host_part = match base[authority_end..].find('/') {
        Some(slash) => &base[..authority_end + slash],
        None => base,
    };
    format!("{host_part}/{name}{params}")
}

#[cfg(test)]
mod tests {
    use super::with_database;

    #[test]
    fn the_database_of_a_url_is_replaced_and_its_parameters_kept() {
        assert_eq!(with_database("postgres://u@h:5/postgres", "t1"), "postgres://u@h:5/t1");
        assert_eq!(with_database("postgres://u@h:5", "t1"), "postgres://u@h:5/t1");
        assert_eq!(
            with_database("postgres://u:p@h/db?sslmode=disable", "t2"),
            "postgres://u:p@h/t2?sslmode=disable"
        );
    }
}
