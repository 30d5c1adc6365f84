//! How to reach a server: [`ConnectOptions`], the retry schedule [`Backoff`], the bearer-token
//! interceptor [`BearerAuth`], and the dialling loop behind [`Client::connect`](crate::Client::connect).
//!
//! A worker fleet and a freshly started server race each other (CI starts both at once; a
//! server restart takes a moment), so dialling retries with exponential backoff and jitter
//! instead of failing on the first refused connection. The jitter keeps a fleet of workers
//! that all lost the server at the same instant from reconnecting in lockstep.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use rand::Rng;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::ClientError;

/// The address the server listens on by default (`robopt-server --listen 127.0.0.1:50051`).
pub const DEFAULT_URL: &str = "http://127.0.0.1:50051";

/// Largest response the client accepts. Far above any page the server sends (1000 trials of
/// the 60-D rover are about 1.5 MB); it exists so a broken peer cannot make us allocate
/// without bound, while tonic's 4 MiB default would be uncomfortably close.
const MAX_RESPONSE_BYTES: usize = 64 * 1024 * 1024;

/// Exponential backoff with "equal jitter": the wait before retry `n` (0-based) is uniform in
/// `[c/2, c]` with ceiling `c = min(max, initial · multiplierⁿ)`. Half the ceiling is always
/// waited, so retries never degenerate into a busy loop, and the random other half spreads a
/// fleet of reconnecting workers apart.
#[derive(Clone, Debug, PartialEq)]
pub struct Backoff {
    /// Ceiling of the first wait.
    pub initial: Duration,
    /// The ceiling never grows past this.
    pub max: Duration,
    /// Growth of the ceiling per retry; values below 1 (or NaN) are treated as 1.
    pub multiplier: f64,
}

impl Default for Backoff {
    /// 100 ms doubling up to 5 s: a server that starts within a second is found within a
    /// second, and one that is down for good is not hammered.
    fn default() -> Self {
        Backoff { initial: Duration::from_millis(100), max: Duration::from_secs(5), multiplier: 2.0 }
    }
}

impl Backoff {
    /// Upper end of the wait before retry `retry` (0-based): `min(max, initial · multiplier^retry)`.
    /// Saturates at `max` instead of overflowing for any `retry`.
    pub fn ceiling(&self, retry: u32) -> Duration {
        let multiplier = self.multiplier.max(1.0);
        let exponent = i32::try_from(retry).unwrap_or(i32::MAX);
        let seconds = self.initial.as_secs_f64() * multiplier.powi(exponent);
        if !seconds.is_finite() || seconds >= self.max.as_secs_f64() {
            self.max
        } else {
            Duration::from_secs_f64(seconds)
        }
    }

    /// The wait before retry `retry` (0-based): uniform in `[ceiling/2, ceiling]`, drawn from
    /// `rng` so tests can fix the schedule.
    pub fn delay<R: Rng + ?Sized>(&self, retry: u32, rng: &mut R) -> Duration {
        let ceiling = self.ceiling(retry);
        let half = ceiling / 2;
        half + (ceiling - half).mul_f64(rng.random::<f64>())
    }
}

/// Where the server is and how to talk to it. Build one with [`ConnectOptions::new`] and
/// override fields with struct-update syntax:
/// `ConnectOptions { token: Some(t), ..ConnectOptions::new("http://host:50051") }`.
#[derive(Clone)]
pub struct ConnectOptions {
    /// Server URL, `http://host:port` or `https://host:port`; a bare `host:port` means `http://`.
    /// Several, comma-separated, name replicas that share one database: calls are balanced
    /// over them, and go on through the others while one is down.
    pub url: String,
    /// Bearer token sent as `authorization: Bearer <token>` on every call, if the server
    /// was started with `--auth-token-file`.
    pub token: Option<String>,
    /// PEM file of the CA that signed the server's certificate, for a private CA. Without it
    /// an `https://` server is verified against the system's root certificates.
    pub tls_ca: Option<PathBuf>,
    /// Name to verify the server certificate against, when it differs from the URL's host
    /// (e.g. connecting to `127.0.0.1` with a certificate for `robopt.internal`).
    pub tls_domain: Option<String>,
    /// Time allowed for one TCP (and TLS) connection attempt.
    pub connect_timeout: Duration,
    /// Deadline for every RPC, sent to the server as `grpc-timeout`; `None` waits as long
    /// as the server takes (a Suggest that fits a model can take seconds).
    pub request_timeout: Option<Duration>,
    /// How many times to re-dial after the first attempt fails (0 = fail at once).
    pub retries: u32,
    /// Waits between connection attempts.
    pub backoff: Backoff,
}

impl ConnectOptions {
    /// Options for `url` with no auth, no TLS, a 5 s connect timeout and 10 retries
    /// (about 25 s in all: long enough for a server that is starting, short enough to give
    /// up on one that is not coming).
    pub fn new(url: impl Into<String>) -> Self {
        ConnectOptions {
            url: url.into(),
            token: None,
            tls_ca: None,
            tls_domain: None,
            connect_timeout: Duration::from_secs(5),
            request_timeout: None,
            retries: 10,
            backoff: Backoff::default(),
        }
    }
}

impl Default for ConnectOptions {
    /// [`ConnectOptions::new`] for [`DEFAULT_URL`].
    fn default() -> Self {
        ConnectOptions::new(DEFAULT_URL)
    }
}

impl fmt::Debug for ConnectOptions {
    // Written by hand so that logging the options never prints the token.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ConnectOptions")
            .field("url", &self.url)
            .field("token", &self.token.as_ref().map(|_| "<redacted>"))
            .field("tls_ca", &self.tls_ca)
            .field("tls_domain", &self.tls_domain)
            .field("connect_timeout", &self.connect_timeout)
            .field("request_timeout", &self.request_timeout)
            .field("retries", &self.retries)
            .field("backoff", &self.backoff)
            .finish()
    }
}

/// Adds `authorization: Bearer <token>` to every request. An interceptor rather than code in
/// each method, so no RPC, present or future, can forget it.
#[derive(Clone)]
pub struct BearerAuth {
    header: Option<MetadataValue<Ascii>>,
}

impl BearerAuth {
    /// An interceptor sending `token`, or nothing when `token` is `None`. Fails if the token
    /// is empty or has characters other than visible ASCII, which no HTTP/2 header can carry
    /// intact (a stray newline from a token file is the usual culprit).
    pub fn new(token: Option<&str>) -> Result<Self, ClientError> {
        let Some(token) = token else {
            return Ok(BearerAuth { header: None });
        };
        if token.is_empty() {
            return Err(ClientError::InvalidToken("the token is empty"));
        }
        if !token.bytes().all(|byte| byte.is_ascii_graphic()) {
            return Err(ClientError::InvalidToken(
                "the token must be visible ASCII with no spaces or newlines",
            ));
        }
        let mut header = MetadataValue::try_from(format!("Bearer {token}"))
            .map_err(|_| ClientError::InvalidToken("the token is not a valid header value"))?;
        // Keeps hyper from printing the value in its debug logs.
        header.set_sensitive(true);
        Ok(BearerAuth { header: Some(header) })
    }
}

impl fmt::Debug for BearerAuth {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BearerAuth").field("sends_token", &self.header.is_some()).finish()
    }
}

impl Interceptor for BearerAuth {
    fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(header) = &self.header {
            request.metadata_mut().insert("authorization", header.clone());
        }
        Ok(request)
    }
}

/// `host:port` → `http://host:port`; URLs with a scheme are kept as they are.
pub(crate) fn normalize_url(url: &str) -> String {
    let url = url.trim();
    if url.contains("://") {
        url.to_string()
    } else {
        format!("http://{url}")
    }
}

/// Builds the endpoint for `opts` without dialling: URL, timeouts, TLS.
pub(crate) fn endpoint(opts: &ConnectOptions) -> Result<Endpoint, ClientError> {
    let url = normalize_url(&opts.url);
    let mut endpoint = Endpoint::from_shared(url.clone())
        .map_err(|source| ClientError::InvalidUrl { url: opts.url.clone(), source })?
        .connect_timeout(opts.connect_timeout)
        .tcp_nodelay(true);
    if let Some(timeout) = opts.request_timeout {
        endpoint = endpoint.timeout(timeout);
    }
    let https = url.starts_with("https://");
    match (&opts.tls_ca, https) {
        (None, false) => {
            if opts.tls_domain.is_some() {
                return Err(ClientError::InvalidOptions(format!(
                    "a TLS domain was given but {url} is not an https:// URL"
                )));
            }
            Ok(endpoint)
        }
        // No CA given: the system's root certificates, as for any public https endpoint.
        (None, true) => {
            let mut tls = ClientTlsConfig::new().with_native_roots();
            if let Some(domain) = &opts.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            endpoint.tls_config(tls).map_err(ClientError::Tls)
        }
        (Some(_), false) => Err(ClientError::InvalidOptions(format!(
            "a TLS CA certificate was given but {url} is not an https:// URL; use https://"
        ))),
        (Some(ca_path), true) => {
            let pem = std::fs::read(ca_path)
                .map_err(|source| ClientError::ReadCa { path: ca_path.clone(), source })?;
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
            if let Some(domain) = &opts.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            endpoint.tls_config(tls).map_err(ClientError::Tls)
        }
    }
}

/// The servers `opts.url` names: one URL, or several comma-separated (replicas).
fn server_urls(opts: &ConnectOptions) -> Vec<String> {
    opts.url.split(',').map(str::trim).filter(|url| !url.is_empty()).map(str::to_string).collect()
}

/// Dials the server, retrying up to `opts.retries` times with [`Backoff`] waits.
///
/// With several URLs (replicas of one database) every round tries each once; the first that
/// answers is enough, and the channel returned balances calls over all of them (tonic's
/// power-of-two-choices balancer). One that is down, or goes down later, is dialled again in
/// the background, while calls go on through the others; a call it was carrying fails with
/// `UNAVAILABLE`, which callers retry.
pub(crate) async fn dial(opts: &ConnectOptions) -> Result<Channel, ClientError> {
    let urls = server_urls(opts);
    let endpoints = urls
        .iter()
        .map(|url| endpoint(&ConnectOptions { url: url.clone(), ..opts.clone() }))
        .collect::<Result<Vec<_>, _>>()?;
    let mut attempts = 0;
    loop {
        attempts += 1;
        let mut failure = None;
        for (endpoint, url) in endpoints.iter().zip(&urls) {
            match endpoint.connect().await {
                Ok(channel) if endpoints.len() == 1 => return Ok(channel),
                Ok(_) => return Ok(Channel::balance_list(endpoints.into_iter())),
                Err(source) if is_permanent(&source) => {
                    return Err(ClientError::TlsHandshake { url: normalize_url(url), source });
                }
                Err(source) => failure = Some((normalize_url(url), source)),
            }
        }
        let Some((url, source)) = failure else {
            return Err(ClientError::InvalidOptions("no server URL given".into()));
        };
        if attempts > opts.retries {
            return Err(ClientError::Unreachable { url, attempts, source });
        }
        let wait = opts.backoff.delay(attempts - 1, &mut rand::rng());
        tracing::debug!(%url, attempts, ?wait, error = %source, "server not reachable yet; retrying");
        tokio::time::sleep(wait).await;
    }
}

fn is_permanent(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(current) = cause {
        if current
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::InvalidData)
        {
            return true;
        }
        cause = current.source();
    }
    false
}

/// Response size limit shared by every generated client we build.
pub(crate) fn max_response_bytes() -> usize {
    MAX_RESPONSE_BYTES
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_comma_separated_url_names_each_replica() {
        let opts = ConnectOptions::new(" a:1, http://b:2 ,,c:3 ");
        assert_eq!(server_urls(&opts), ["a:1", "http://b:2", "c:3"]);
        assert_eq!(server_urls(&ConnectOptions::new("a:1")), ["a:1"]);
    }

    #[tokio::test]
    async fn replicas_are_dialled_until_one_answers_and_all_down_is_unreachable() {
        let closed = || {
            let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
            listener.local_addr().expect("addr").port()
        };
        let (down, also_down) = (closed(), closed());
        let quick = |url: String| ConnectOptions { retries: 0, ..ConnectOptions::new(url) };
        let err = dial(&quick(format!("127.0.0.1:{down},127.0.0.1:{also_down}"))).await.expect_err("none up");
        assert!(matches!(&err, ClientError::Unreachable { attempts: 1, .. }), "{err}");
        // One replica up is enough: the balanced channel is returned.
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let up = listener.local_addr().expect("addr").port();
        let accept = tokio::spawn(async move { listener.accept().await.map(drop) });
        dial(&quick(format!("127.0.0.1:{down},127.0.0.1:{up}"))).await.expect("one replica answers");
        accept.await.expect("join").expect("the live replica was dialled");
        let empty = dial(&quick(" , ".into())).await.expect_err("no URL");
        assert!(matches!(empty, ClientError::InvalidOptions(_)), "{empty}");
    }

    #[test]
    fn backoff_ceiling_doubles_from_initial_and_saturates_at_max() {
        let backoff = Backoff::default();
        let ceilings: Vec<u128> = (0..9).map(|retry| backoff.ceiling(retry).as_millis()).collect();
        assert_eq!(ceilings, [100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000]);
    }

    #[test]
    fn backoff_ceiling_does_not_overflow_for_huge_retry_counts() {
        let backoff = Backoff::default();
        assert_eq!(backoff.ceiling(u32::MAX), Duration::from_secs(5));
        let aggressive = Backoff { multiplier: 1e300, ..Backoff::default() };
        assert_eq!(aggressive.ceiling(3), Duration::from_secs(5));
    }

    #[test]
    fn backoff_multiplier_below_one_or_nan_keeps_the_initial_wait() {
        let shrinking = Backoff { multiplier: 0.5, ..Backoff::default() };
        assert_eq!(shrinking.ceiling(4), Duration::from_millis(100));
        let nan = Backoff { multiplier: f64::NAN, ..Backoff::default() };
        assert_eq!(nan.ceiling(4), Duration::from_millis(100));
    }

    #[test]
    fn backoff_delay_stays_between_half_the_ceiling_and_the_ceiling() {
        let backoff = Backoff::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for retry in 0..12 {
            let ceiling = backoff.ceiling(retry);
            for _ in 0..200 {
                let delay = backoff.delay(retry, &mut rng);
                assert!(
                    delay >= ceiling / 2 && delay <= ceiling,
                    "retry {retry}: {delay:?} vs ceiling {ceiling:?}"
                );
            }
        }
    }

    #[test]
    fn backoff_delay_is_jittered_and_reproducible_for_a_seed() {
        let backoff = Backoff::default();
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..6).map(|retry| backoff.delay(retry, &mut rng)).collect::<Vec<_>>()
        };
        assert_eq!(draw(1), draw(1));
        assert_ne!(draw(1), draw(2));
        // The jitter really spreads draws over the upper half of the ceiling: over many draws
        // at one retry, the spread is a good part of the half-width (uniform: about 98%).
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let delays: Vec<f64> = (0..500).map(|_| backoff.delay(2, &mut rng).as_secs_f64()).collect();
        let (low, high) = delays.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &d| (lo.min(d), hi.max(d)));
        assert!(high - low > 0.9 * 0.2, "spread {low}..{high}");
        let mean = delays.iter().sum::<f64>() / delays.len() as f64;
        assert!((mean - 0.3).abs() < 0.01, "mean {mean} should be near 3/4 of the 0.4 s ceiling");
    }

    #[test]
    fn bearer_auth_adds_the_authorization_header() {
        let mut auth = BearerAuth::new(Some("s3cret-token")).unwrap();
        let request = auth.call(tonic::Request::new(())).unwrap();
        assert_eq!(request.metadata().get("authorization").unwrap().to_str().unwrap(), "Bearer s3cret-token");
    }

    #[test]
    fn bearer_auth_without_a_token_adds_nothing() {
        let mut auth = BearerAuth::new(None).unwrap();
        let request = auth.call(tonic::Request::new(())).unwrap();
        assert!(request.metadata().get("authorization").is_none());
    }

    #[test]
    fn bearer_auth_rejects_empty_tokens_and_tokens_with_whitespace() {
        assert!(matches!(BearerAuth::new(Some("")), Err(ClientError::InvalidToken(_))));
        assert!(matches!(BearerAuth::new(Some("abc\n")), Err(ClientError::InvalidToken(_))));
        assert!(matches!(BearerAuth::new(Some("a b")), Err(ClientError::InvalidToken(_))));
        assert!(matches!(BearerAuth::new(Some("ключ")), Err(ClientError::InvalidToken(_))));
    }

    #[test]
    fn debug_output_never_shows_the_token() {
        let opts = ConnectOptions { token: Some("s3cret-token".into()), ..ConnectOptions::default() };
        assert!(!format!("{opts:?}").contains("s3cret"));
        assert!(!format!("{:?}", BearerAuth::new(Some("s3cret-token")).unwrap()).contains("s3cret"));
    }

    #[derive(Debug)]
    struct Wrapper(std::io::Error);
    impl fmt::Display for Wrapper {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("connect failed")
        }
    }
    impl std::error::Error for Wrapper {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn rejected_certificates_are_permanent_and_refused_connections_are_not() {
        let bad_certificate =
            Wrapper(std::io::Error::new(std::io::ErrorKind::InvalidData, "invalid peer certificate"));
        assert!(is_permanent(&bad_certificate));
        let refused = Wrapper(std::io::Error::from(std::io::ErrorKind::ConnectionRefused));
        assert!(!is_permanent(&refused));
        assert!(!is_permanent(&std::io::Error::from(std::io::ErrorKind::TimedOut)));
    }

    #[test]
    fn bare_host_port_means_http() {
        assert_eq!(normalize_url("127.0.0.1:50051"), "http://127.0.0.1:50051");
        assert_eq!(normalize_url(" https://h:1 "), "https://h:1");
    }

    #[test]
    fn tls_options_must_match_the_url_scheme() {
        // https without a CA trusts the system's roots (a public endpoint).
        let https_without_ca = ConnectOptions::new("https://127.0.0.1:1");
        assert!(endpoint(&https_without_ca).is_ok());
        let ca_with_http =
            ConnectOptions { tls_ca: Some("ca.pem".into()), ..ConnectOptions::new("http://127.0.0.1:1") };
        assert!(matches!(endpoint(&ca_with_http), Err(ClientError::InvalidOptions(_))));
        let missing_ca = ConnectOptions {
            tls_ca: Some("/nonexistent/ca.pem".into()),
            ..ConnectOptions::new("https://127.0.0.1:1")
        };
        assert!(matches!(endpoint(&missing_ca), Err(ClientError::ReadCa { .. })));
    }

    #[test]
    fn unparseable_urls_are_rejected_before_dialling() {
        let opts = ConnectOptions::new("http://bad host:50051");
        assert!(matches!(endpoint(&opts), Err(ClientError::InvalidUrl { .. })));
    }
}
