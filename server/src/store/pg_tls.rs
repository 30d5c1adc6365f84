//! TLS to PostgreSQL: libpq's `sslmode` and `sslrootcert` on a `--database` URL, over rustls.
//!
//! tokio-postgres understands `sslmode` disable, prefer and require only, and no
//! `sslrootcert`, so [`database_config`] takes both off the URL itself, hands tokio-postgres
//! the rest, and builds the connector:
//! - `disable`, `prefer` (the default): no TLS. robopt does not try libpq's unverified TLS
//!   for `prefer`: a connection nobody can check is not worth the handshake.
//! - `require` and `verify-ca`: TLS, the server's certificate chain checked against the CAs
//!   of `sslrootcert` (a PEM file), or the system's roots without one. libpq's `require`
//!   checks nothing unless it finds a root file; robopt's always checks, so give the CA.
//! - `verify-full`: the same, and the certificate must name the host connected to.
//!
//! Managed databases (RDS, Cloud SQL, Azure) publish their CA bundle for `sslrootcert`.

use super::StoreError;
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::client::WebPkiServerVerifier;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{CertificateError, ClientConfig, DigitallySignedStruct, RootCertStore, SignatureScheme};
use std::sync::Arc;
use tokio_postgres_rustls::MakeRustlsConnect;

/// How the connections to the database are made.
pub enum DatabaseTls {
    /// Plain TCP (or a Unix socket).
    Off,
    /// TLS with a verified certificate.
    On(MakeRustlsConnect),
}

/// The `sslmode` values robopt accepts, libpq's names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SslMode {
    Disable,
    Prefer,
    Require,
    VerifyCa,
    VerifyFull,
}

/// Parses a `--database` URL (`postgres://…?sslmode=verify-full&sslrootcert=/ca.pem`, or
/// libpq's `key=value` form) into the connection settings and the TLS to use.
pub fn database_config(url: &str) -> Result<(tokio_postgres::Config, DatabaseTls), StoreError> {
    let bad = |message: String| StoreError::Database(format!("--database: {message}"));
    let (rest, mode) = take_parameter(url, "sslmode");
    let (rest, root_file) = take_parameter(&rest, "sslrootcert");
    let mode = match mode.as_deref() {
        None | Some("prefer") => SslMode::Prefer,
        Some("disable") => SslMode::Disable,
        Some("require") => SslMode::Require,
        Some("verify-ca") => SslMode::VerifyCa,
        Some("verify-full") => SslMode::VerifyFull,
        Some(other) => {
            return Err(bad(format!(
                "sslmode={other} is not one of disable, prefer, require, verify-ca, verify-full"
            )))
        }
    };
    let mut config: tokio_postgres::Config = rest
        .parse()
        .map_err(|err| StoreError::Database(format!("--database is not a PostgreSQL URL: {err}")))?;
    if matches!(mode, SslMode::Disable | SslMode::Prefer) {
        if root_file.is_some() {
            return Err(bad(
                "sslrootcert is given but sslmode does not ask for TLS; add sslmode=verify-full".into(),
            ));
        }
        config.ssl_mode(tokio_postgres::config::SslMode::Disable);
        return Ok((config, DatabaseTls::Off));
    }
    config.ssl_mode(tokio_postgres::config::SslMode::Require);
    let roots = match &root_file {
        Some(path) => roots_from_file(path).map_err(bad)?,
        None => system_roots().map_err(bad)?,
    };
    // ring, the provider tonic's TLS already uses: rustls 0.23.48 deprecates it for lacking
    // post-quantum key exchange, which only its aws-lc-rs provider (a C and CMake build) has.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let verifier = WebPkiServerVerifier::builder_with_provider(Arc::new(roots), provider.clone())
        .build()
        .map_err(|err| bad(format!("the CA certificates cannot verify anything: {err}")))?;
    let builder = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|err| bad(format!("TLS versions: {err}")))?;
    let tls = if mode == SslMode::VerifyFull {
        builder.with_webpki_verifier(verifier).with_no_client_auth()
    } else {
        builder
            .dangerous()
            .with_custom_certificate_verifier(Arc::new(AnyName(verifier)))
            .with_no_client_auth()
    };
    Ok((config, DatabaseTls::On(MakeRustlsConnect::new(tls))))
}

/// The value of `key` in `url` and the URL without it: a `?`/`&` query parameter of the URL
/// form, or a `key=value` word of libpq's form (values without spaces or quotes).
fn take_parameter(url: &str, key: &str) -> (String, Option<String>) {
    let prefix = format!("{key}=");
    if url.starts_with("postgres://") || url.starts_with("postgresql://") {
        let Some((base, query)) = url.split_once('?') else { return (url.to_string(), None) };
        let mut value = None;
        let kept: Vec<&str> = query
            .split('&')
            .filter(|pair| match pair.strip_prefix(&prefix) {
                Some(found) => {
                    value =
                        Some(percent_encoding::percent_decode_str(found).decode_utf8_lossy().into_owned());
                    false
                }
                None => true,
            })
            .collect();
        let rest = if kept.is_empty() { base.to_string() } else { format!("{base}?{}", kept.join("&")) };
        (rest, value)
    } else {
        let mut value = None;
        let kept: Vec<&str> = url
            .split_whitespace()
            .filter(|word| match word.strip_prefix(&prefix) {
                Some(found) => {
                    value = Some(found.to_string());
                    false
                }
                None => true,
            })
            .collect();
        (kept.join(" "), value)
    }
}

fn roots_from_file(path: &str) -> Result<RootCertStore, String> {
    let certificates: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(path)
        .and_then(|certificates| certificates.collect())
        .map_err(|err| format!("sslrootcert {path:?}: {err}"))?;
    let mut roots = RootCertStore::empty();
    let (added, _ignored) = roots.add_parsable_certificates(certificates);
    if added == 0 {
        return Err(format!("sslrootcert {path:?} holds no usable CA certificate (PEM, BEGIN CERTIFICATE)"));
    }
    Ok(roots)
}

fn system_roots() -> Result<RootCertStore, String> {
    let found = rustls_native_certs::load_native_certs();
    let mut roots = RootCertStore::empty();
    roots.add_parsable_certificates(found.certs);
    if roots.is_empty() {
        return Err(
            "TLS asked for without sslrootcert, and the system has no CA certificates; give the database's CA with sslrootcert=FILE"
                .into(),
        );
    }
    Ok(roots)
}

/// Checks the chain as `verify-full` does but accepts a certificate that names another host
/// (`require`, `verify-ca`).
#[derive(Debug)]
struct AnyName(Arc<WebPkiServerVerifier>);

impl ServerCertVerifier for AnyName {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        intermediates: &[CertificateDer<'_>],
        server_name: &ServerName<'_>,
        ocsp_response: &[u8],
        now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        match self.0.verify_server_cert(end_entity, intermediates, server_name, ocsp_response, now) {
            Err(rustls::Error::InvalidCertificate(
                CertificateError::NotValidForName | CertificateError::NotValidForNameContext { .. },
            )) => Ok(ServerCertVerified::assertion()),
            other => other,
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        self.0.verify_tls12_signature(message, cert, dss)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        self.0.verify_tls13_signature(message, cert, dss)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.0.supported_verify_schemes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_parameters_come_off_both_url_forms() {
        let (rest, mode) =
            take_parameter("postgres://u@h:5/db?sslmode=verify-full&sslrootcert=%2Ftmp%2Fca.pem", "sslmode");
        assert_eq!(
            (rest.as_str(), mode.as_deref()),
            ("postgres://u@h:5/db?sslrootcert=%2Ftmp%2Fca.pem", Some("verify-full"))
        );
        let (rest, root) = take_parameter(&rest, "sslrootcert");
        assert_eq!((rest.as_str(), root.as_deref()), ("postgres://u@h:5/db", Some("/tmp/ca.pem")));
        let (rest, mode) = take_parameter("postgres://u@h/db?connect_timeout=3&sslmode=require", "sslmode");
        assert_eq!(
            (rest.as_str(), mode.as_deref()),
            ("postgres://u@h/db?connect_timeout=3", Some("require"))
        );
        let (rest, root) = take_parameter("host=h user=u sslrootcert=/ca.pem dbname=d", "sslrootcert");
        assert_eq!((rest.as_str(), root.as_deref()), ("host=h user=u dbname=d", Some("/ca.pem")));
        assert_eq!(take_parameter("postgres://h/db", "sslmode"), ("postgres://h/db".to_string(), None));
    }

    #[test]
    fn modes_without_tls_connect_plainly_and_bad_settings_say_what_to_fix() {
        for url in ["postgres://h/db", "postgres://h/db?sslmode=prefer", "host=h sslmode=disable"] {
            let (config, tls) = database_config(url).expect(url);
            assert!(matches!(tls, DatabaseTls::Off), "{url}");
            assert_eq!(config.get_ssl_mode(), tokio_postgres::config::SslMode::Disable, "{url}");
        }
        let message = |url: &str| match database_config(url) {
            Err(err) => err.to_string(),
            Ok(_) => panic!("{url} was accepted"),
        };
        assert!(message("postgres://h/db?sslmode=allow").contains("sslmode=allow is not one of"));
        assert!(message("postgres://h/db?sslrootcert=/ca.pem").contains("add sslmode=verify-full"));
        let missing = message("postgres://h/db?sslmode=verify-full&sslrootcert=/nonexistent/ca.pem");
        assert!(missing.contains("sslrootcert \"/nonexistent/ca.pem\""), "{missing}");
        let dir = tempfile::tempdir().expect("tempdir");
        let junk = dir.path().join("junk.pem");
        std::fs::write(&junk, "not a certificate\n").expect("write");
        let junk_message =
            message(&format!("postgres://h/db?sslmode=verify-ca&sslrootcert={}", junk.display()));
        assert!(junk_message.contains("no usable CA certificate"), "{junk_message}");
    }
}
