//! [`SocketEvaluator`]: an objective served by an external process (the MuJoCo pusher, a real
//! robot's controller) over TCP, as newline-delimited JSON (docs/design.md §5.2).
//!
//! # Protocol
//! One JSON value per line, UTF-8, `\n`-terminated, many requests per connection:
//! - request `{"id": 7, "x": [0.1, 2.0]}` or a batch, a JSON array of such objects;
//! - reply `{"id": 7, "value": 1.25}` or `{"id": 7, "error": "why"}`, one per request, in any
//!   order, each on its own line or together in one JSON array;
//! - `{"describe": true}` (no id) asks for the space; the reply
//!   `{"name": "mujoco-push3", "dim": 3, "lower": […], "upper": […], "names": […],
//!   "goal": "minimize"}` is how the worker learns dimension, bounds, names and goal.
//!   `names` is optional (default `x1..xd`).
//!
//! The space comes either from `describe` ([`SocketEvaluator::connect`]) or from the same JSON
//! in a file ([`SocketSpace::from_json`], [`SocketEvaluator::with_space`]) for servers that do
//! not implement `describe`. We chose the server as the default source of truth so a worker
//! cannot be configured with bounds that disagree with the simulator it drives.
//!
//! # Failure handling
//! Nothing the peer does can crash the caller; every problem becomes an [`EvalError`] with
//! the reason, which the worker reports as the trial's failure:
//! - a connection that is refused, reset or closed before the reply is re-dialled and the
//!   unanswered requests re-sent, up to [`SocketOptions::reconnect_attempts`] times
//!   (evaluations are assumed repeatable; replies are matched by id, so nothing is counted
//!   twice);
//! - no reply within [`SocketOptions::timeout`] is [`EvalError::Timeout`] (not retried: the
//!   peer may still be computing, and resending would only queue more work);
//! - garbage, a line over [`SocketOptions::max_line_bytes`], a reply for an id we did not send
//!   or a duplicate reply is [`EvalError::Protocol`];
//! - an `error` reply is [`EvalError::Remote`]; a reply without a finite `value` (including
//!   Python's bare `NaN`/`Infinity`) is [`EvalError::Undefined`].
//!
//! After a timeout or a protocol error the connection is dropped (its stream position is no
//! longer trusted); healthy connections return to a small pool, so K concurrent callers use
//! up to K connections and the peer can serve them in parallel.

use crate::evaluator::{check_point, EvalError, Evaluator, Goal, Parameter};
use serde::Deserialize;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::io::{self, BufRead, BufReader, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Timeouts and limits of a [`SocketEvaluator`].
#[derive(Debug, Clone, PartialEq)]
pub struct SocketOptions {
    /// Longest wait for all replies of one call (one point, or one batch), from the moment
    /// the request is sent.
    pub timeout: Duration,
    /// Longest wait for a TCP connection to be accepted.
    pub connect_timeout: Duration,
    /// Longest reply line accepted, in bytes, so a broken peer cannot make us buffer without
    /// bound.
    pub max_line_bytes: usize,
    /// How many times a call re-dials after a dropped or refused connection.
    pub reconnect_attempts: u32,
}

impl Default for SocketOptions {
    /// 60 s per call (a MuJoCo push takes ~15 ms; a real robot episode far longer is
    /// expected to raise it), 5 s to connect, 1 MiB lines, 2 reconnects.
    fn default() -> Self {
        SocketOptions {
            timeout: Duration::from_secs(60),
            connect_timeout: Duration::from_secs(5),
            max_line_bytes: 1 << 20,
            reconnect_attempts: 2,
        }
    }
}

/// The search space and goal of a socket-served objective: the validated content of a
/// `describe` reply or spec file.
#[derive(Debug, Clone, PartialEq)]
pub struct SocketSpace {
    /// The peer's name for its objective, e.g. `mujoco-push3`.
    pub name: String,
    /// Inputs with bounds, in the peer's units.
    pub parameters: Vec<Parameter>,
    /// Whether lower or higher is better.
    pub goal: Goal,
}

/// Largest `dim` a described space may have: the server's limit on a study's parameters (its
/// Sobol design's), so a larger space could never be optimized anyway.
const MAX_DESCRIBED_DIM: usize = robopt_rules::MAX_PARAMETERS;

/// Wire form of a `describe` reply (and of a socket spec file).
#[derive(Debug, Deserialize)]
struct DescribeReply {
    name: Option<String>,
    dim: usize,
    lower: Vec<f64>,
    upper: Vec<f64>,
    names: Option<Vec<String>>,
    goal: Option<String>,
    error: Option<String>,
}

impl SocketSpace {
    /// Parses and validates the `describe` JSON (`name`, `dim`, `lower`, `upper`, optional
    /// `names`, `goal` `"minimize"`/`"maximize"`, default minimize). Every problem found is
    /// listed in one [`EvalError::Config`].
    pub fn from_json(text: &str) -> Result<SocketSpace, EvalError> {
        let reply: DescribeReply =
            serde_json::from_str(text).map_err(|e| EvalError::Config(format!("describe reply: {e}")))?;
        SocketSpace::try_from(reply)
    }
}

impl TryFrom<DescribeReply> for SocketSpace {
    type Error = EvalError;

    fn try_from(reply: DescribeReply) -> Result<SocketSpace, EvalError> {
        if let Some(message) = reply.error {
            return Err(EvalError::Config(format!("describe was refused: {message}")));
        }
        let dim = reply.dim;
        // Checked before anything is sized by it: a peer's `dim` of 10¹² must be an error,
        // not an allocation.
        if !(1..=MAX_DESCRIBED_DIM).contains(&dim) {
            return Err(EvalError::Config(format!(
                "describe reply: `dim` must be 1 to {MAX_DESCRIBED_DIM} (a study's parameter limit), got {dim}"
            )));
        }
        let mut problems = Vec::new();
        if reply.lower.len() != dim || reply.upper.len() != dim {
            problems.push(format!(
                "`lower` and `upper` need {dim} entries each (got {} and {})",
                reply.lower.len(),
                reply.upper.len()
            ));
        }
        let names = reply.names.unwrap_or_else(|| (1..=dim).map(|i| format!("x{i}")).collect());
        if names.len() != dim {
            problems.push(format!("`names` needs {dim} entries (got {})", names.len()));
        }
        // The rules every study spec follows (names, uniqueness, bounds), so a described space
        // can become a study. Bounds missing from a short list were reported above.
        let views = names.iter().enumerate().map(|(index, name)| {
            let (min, max) = match (reply.lower.get(index), reply.upper.get(index)) {
                (Some(&min), Some(&max)) => (min, max),
                _ => (0.0, 1.0),
            };
            robopt_rules::ParameterView {
                name,
                kind: Some(robopt_rules::KindView::Double { min, max, log: false }),
            }
        });
        problems.extend(
            robopt_rules::parameters(views)
                .into_iter()
                .map(|violation| violation.to_string().replace(".double", " bounds (lower, upper)")),
        );
        let goal = match reply.goal.as_deref() {
            None => Goal::Minimize,
            Some(word) => Goal::parse(word).unwrap_or_else(|| {
                problems.push(format!("goal {word:?} is neither \"minimize\" nor \"maximize\""));
                Goal::Minimize
            }),
        };
        if !problems.is_empty() {
            return Err(EvalError::Config(format!("describe reply: {}", problems.join("; "))));
        }
        let parameters = names
            .into_iter()
            .zip(reply.lower.iter().zip(&reply.upper))
            .map(|(name, (&lower, &upper))| Parameter::new(name, lower, upper))
            .collect();
        Ok(SocketSpace { name: reply.name.unwrap_or_else(|| "socket".to_string()), parameters, goal })
    }
}

/// An [`Evaluator`] whose values come from a peer over TCP. See the module docs for the
/// protocol and how failures are reported. Safe to share between threads: each call uses a
/// connection of its own from a small pool.
#[derive(Debug)]
pub struct SocketEvaluator {
    address: String,
    space: SocketSpace,
    description: String,
    options: SocketOptions,
    idle_connections: Mutex<Vec<Connection>>,
    next_request_id: AtomicU64,
}

impl SocketEvaluator {
    /// Connects to `address` (`host:port`), asks for the space with `{"describe": true}` and
    /// keeps the connection for the first evaluation.
    pub fn connect(address: &str, options: SocketOptions) -> Result<SocketEvaluator, EvalError> {
        let mut connection = Connection::open(address, &options)?;
        let reply = connection.describe(address, &options)?;
        let space = SocketSpace::from_json(&reply)?;
        let evaluator = SocketEvaluator::with_space(address, space, options);
        evaluator.release(connection);
        Ok(evaluator)
    }

    /// An evaluator for `address` with a space given by the caller (e.g. from a spec file);
    /// it connects on first use.
    pub fn with_space(address: &str, space: SocketSpace, options: SocketOptions) -> SocketEvaluator {
        let description = format!(
            "objective `{}` served over TCP at {address} ({} inputs); {}",
            space.name,
            space.parameters.len(),
            space.goal
        );
        SocketEvaluator {
            address: address.to_string(),
            space,
            description,
            options,
            idle_connections: Mutex::new(Vec::new()),
            next_request_id: AtomicU64::new(1),
        }
    }

    /// The peer's name for its objective (from `describe` or the spec file).
    pub fn remote_name(&self) -> &str {
        &self.space.name
    }

    /// The address this evaluator talks to.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// Takes an idle connection from the pool, if any.
    fn take_idle(&self) -> Option<Connection> {
        self.idle_connections.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).pop()
    }

    /// Returns a healthy connection to the pool.
    fn release(&self, connection: Connection) {
        self.idle_connections.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(connection);
    }

    /// Sends the points as one request (a single object for one point, an array otherwise)
    /// and collects one result per point, re-dialling on dropped connections.
    fn call(&self, points: &[&[f64]]) -> Vec<Result<f64, EvalError>> {
        let ids: Vec<u64> =
            points.iter().map(|_| self.next_request_id.fetch_add(1, Ordering::Relaxed)).collect();
        let mut results: Vec<Option<Result<f64, EvalError>>> = vec![None; points.len()];
        let mut attempt = 0;
        loop {
            let unanswered: Vec<usize> = (0..points.len()).filter(|&i| results[i].is_none()).collect();
            if unanswered.is_empty() {
                break;
            }
            let requests: Vec<(u64, &[f64])> = unanswered.iter().map(|&i| (ids[i], points[i])).collect();
            match self.exchange(&requests) {
                Exchange::Done(replies) => {
                    fill(&mut results, &ids, replies);
                    break;
                }
                Exchange::Dropped(replies) => {
                    fill(&mut results, &ids, replies);
                    if attempt >= self.options.reconnect_attempts {
                        let reason = format!(
                            "connection closed before every reply arrived ({} attempts)",
                            attempt + 1
                        );
                        fail_unanswered(&mut results, &self.connection_error(reason));
                        break;
                    }
                    attempt += 1;
                }
                Exchange::Failed(replies, error) => {
                    fill(&mut results, &ids, replies);
                    if matches!(error, EvalError::Connection { .. })
                        && attempt < self.options.reconnect_attempts
                    {
                        attempt += 1;
                        continue;
                    }
                    fail_unanswered(&mut results, &error);
                    break;
                }
            }
        }
        results
            .into_iter()
            .map(|result| result.unwrap_or_else(|| Err(self.protocol_error("no reply"))))
            .collect()
    }

    /// One round: get a connection, send the requests, read until every id is answered.
    fn exchange(&self, requests: &[(u64, &[f64])]) -> Exchange {
        let mut connection = match self.take_idle() {
            Some(connection) => connection,
            None => match Connection::open(&self.address, &self.options) {
                Ok(connection) => connection,
                Err(error) => return Exchange::Failed(HashMap::new(), error),
            },
        };
        let request = if requests.len() == 1 {
            json!({"id": requests[0].0, "x": requests[0].1})
        } else {
            Value::Array(requests.iter().map(|(id, x)| json!({"id": id, "x": x})).collect())
        };
        if connection.send(&request.to_string()).is_err() {
            // A pooled connection the peer closed while idle; a fresh one may work.
            return Exchange::Dropped(HashMap::new());
        }
        let deadline = Instant::now() + self.options.timeout;
        let mut replies: HashMap<u64, Result<f64, EvalError>> = HashMap::new();
        while replies.len() < requests.len() {
            let line = match connection.read_line(deadline, self.options.max_line_bytes) {
                Ok(Some(line)) => line,
                Ok(None) => return Exchange::Dropped(replies),
                Err(ReadError::TimedOut) => {
                    let error = EvalError::Timeout {
                        address: self.address.clone(),
                        seconds: self.options.timeout.as_secs_f64(),
                    };
                    return Exchange::Failed(replies, error);
                }
                Err(ReadError::TooLong) => {
                    let reason = format!("reply line longer than {} bytes", self.options.max_line_bytes);
                    return Exchange::Failed(replies, self.protocol_error(reason));
                }
                Err(ReadError::Io(error)) if is_disconnect(&error) => return Exchange::Dropped(replies),
                Err(ReadError::Io(error)) => {
                    return Exchange::Failed(replies, self.connection_error(error.to_string()))
                }
            };
            if line.trim().is_empty() {
                continue;
            }
            if let Err(error) = self.absorb_line(&line, requests, &mut replies) {
                return Exchange::Failed(replies, error);
            }
        }
        self.release(connection);
        Exchange::Done(replies)
    }

    /// Parses one reply line (an object or an array of objects) into `replies`.
    fn absorb_line(
        &self,
        line: &str,
        requests: &[(u64, &[f64])],
        replies: &mut HashMap<u64, Result<f64, EvalError>>,
    ) -> Result<(), EvalError> {
        let value = parse_reply_json(line)
            .ok_or_else(|| self.protocol_error(format!("not JSON: {}", excerpt(line))))?;
        let objects = match value {
            Value::Array(items) => items,
            object @ Value::Object(_) => vec![object],
            other => {
                return Err(self.protocol_error(format!(
                    "expected an object or array, got {}",
                    excerpt(&other.to_string())
                )))
            }
        };
        for object in objects {
            let Value::Object(fields) = object else {
                return Err(self.protocol_error("a batch reply holds a non-object".to_string()));
            };
            let id = match fields.get("id") {
                // `"id": null` is how a peer says it could not read our id.
                Some(Value::Null) | None => {
                    // The peer could not tell which request it answers (it failed to parse
                    // ours): every outstanding request gets its message.
                    let message =
                        fields.get("error").and_then(Value::as_str).unwrap_or("reply without an id");
                    return Err(EvalError::Remote {
                        address: self.address.clone(),
                        message: message.to_string(),
                    });
                }
                Some(id) => {
                    id.as_u64().ok_or_else(|| self.protocol_error(format!("id {id} is not a request id")))?
                }
            };
            if !requests.iter().any(|(request_id, _)| *request_id == id) {
                return Err(
                    self.protocol_error(format!("reply for id {id}, which was not asked on this connection"))
                );
            }
            if replies.contains_key(&id) {
                return Err(self.protocol_error(format!("second reply for id {id}")));
            }
            let outcome = if let Some(error) = fields.get("error") {
                let message = error.as_str().map_or_else(|| error.to_string(), str::to_string);
                Err(EvalError::Remote { address: self.address.clone(), message })
            } else {
                match fields.get("value") {
                    Some(Value::Number(number)) => {
                        number.as_f64().filter(|v| v.is_finite()).ok_or_else(|| EvalError::Undefined {
                            evaluator: "socket".into(),
                            reason: format!("value {number} is not finite"),
                        })
                    }
                    Some(Value::Null) => Err(EvalError::Undefined {
                        evaluator: "socket".into(),
                        reason: "the peer sent a non-finite value (NaN or Infinity)".into(),
                    }),
                    Some(other) => {
                        Err(self
                            .protocol_error(format!("value {} is not a number", excerpt(&other.to_string()))))
                    }
                    None => {
                        Err(self.protocol_error(format!("reply for id {id} has neither `value` nor `error`")))
                    }
                }
            };
            replies.insert(id, outcome);
        }
        Ok(())
    }

    /// An [`EvalError::Protocol`] for this peer.
    fn protocol_error(&self, reason: impl Into<String>) -> EvalError {
        EvalError::Protocol { address: self.address.clone(), reason: reason.into() }
    }

    /// An [`EvalError::Connection`] for this peer.
    fn connection_error(&self, reason: impl Into<String>) -> EvalError {
        EvalError::Connection { address: self.address.clone(), reason: reason.into() }
    }
}

/// How one round of [`SocketEvaluator::exchange`] ended; each carries the replies that did
/// arrive.
enum Exchange {
    /// Every request answered; the connection went back to the pool.
    Done(HashMap<u64, Result<f64, EvalError>>),
    /// The peer closed or reset the connection; the rest may be re-sent on a new one.
    Dropped(HashMap<u64, Result<f64, EvalError>>),
    /// A failure that applies to every unanswered request.
    Failed(HashMap<u64, Result<f64, EvalError>>, EvalError),
}

/// Moves replies into the result slots of the points they answer.
fn fill(
    results: &mut [Option<Result<f64, EvalError>>],
    ids: &[u64],
    mut replies: HashMap<u64, Result<f64, EvalError>>,
) {
    for (slot, id) in results.iter_mut().zip(ids) {
        if let Some(outcome) = replies.remove(id) {
            *slot = Some(outcome);
        }
    }
}

/// Gives every unanswered point `error`.
fn fail_unanswered(results: &mut [Option<Result<f64, EvalError>>], error: &EvalError) {
    for slot in results.iter_mut().filter(|slot| slot.is_none()) {
        *slot = Some(Err(error.clone()));
    }
}

/// Whether an I/O error means the peer went away (as opposed to a local fault).
fn is_disconnect(error: &io::Error) -> bool {
    matches!(
        error.kind(),
        io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::BrokenPipe
            | io::ErrorKind::UnexpectedEof
            | io::ErrorKind::NotConnected
    )
}

/// Parses a reply line, accepting Python's bare `NaN`/`Infinity` (what `json.dumps` writes for
/// non-finite floats) as `null` so the reply keeps its id and becomes a clear failure.
fn parse_reply_json(line: &str) -> Option<Value> {
    serde_json::from_str(line).ok().or_else(|| {
        let patched = line.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null");
        serde_json::from_str(&patched).ok()
    })
}

/// The first 80 characters of `text`, for error messages about long garbage.
fn excerpt(text: &str) -> String {
    let trimmed = text.trim();
    match trimmed.char_indices().nth(80) {
        Some((cut, _)) => format!("{:?}…", &trimmed[..cut]),
        None => format!("{trimmed:?}"),
    }
}

/// Why [`Connection::read_line`] returned no line.
enum ReadError {
    /// The deadline passed.
    TimedOut,
    /// The line exceeded the cap.
    TooLong,
    /// Any other I/O error.
    Io(io::Error),
}

/// One TCP connection: a buffered reader and the writer half.
#[derive(Debug)]
struct Connection {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl Connection {
    /// Dials `address` (each resolved address in turn) within the connect timeout.
    fn open(address: &str, options: &SocketOptions) -> Result<Connection, EvalError> {
        let connection_error =
            |reason: String| EvalError::Connection { address: address.to_string(), reason };
        let addresses = address
            .to_socket_addrs()
            .map_err(|e| connection_error(format!("cannot resolve address: {e}")))?;
        let mut last_error = None;
        for socket_address in addresses {
            match TcpStream::connect_timeout(&socket_address, options.connect_timeout) {
                Ok(stream) => {
                    // A peer that stops reading must not block a request forever: writes
                    // time out like replies do.
                    stream
                        .set_write_timeout(Some(options.timeout))
                        .map_err(|e| connection_error(e.to_string()))?;
                    let writer = stream.try_clone().map_err(|e| connection_error(e.to_string()))?;
                    // Requests are single small lines; send them at once.
                    let _ = stream.set_nodelay(true);
                    return Ok(Connection { reader: BufReader::new(stream), writer });
                }
                Err(error) => last_error = Some(error),
            }
        }
        Err(connection_error(match last_error {
            Some(error) => format!("cannot connect: {error}"),
            None => "address resolved to nothing".to_string(),
        }))
    }

    /// Writes `line` and a newline.
    fn send(&mut self, line: &str) -> io::Result<()> {
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        self.writer.write_all(&bytes)?;
        self.writer.flush()
    }

    /// Reads one `\n`-terminated line before `deadline`, at most `max_bytes` long. `Ok(None)`
    /// is a clean close between lines; a close in mid-line is an `UnexpectedEof` error.
    fn read_line(&mut self, deadline: Instant, max_bytes: usize) -> Result<Option<String>, ReadError> {
        let mut line = Vec::new();
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(ReadError::TimedOut);
            }
            self.reader.get_ref().set_read_timeout(Some(remaining)).map_err(ReadError::Io)?;
            let buffer = match self.reader.fill_buf() {
                Ok(buffer) => buffer,
                Err(error) if matches!(error.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                    return Err(ReadError::TimedOut)
                }
                Err(error) if error.kind() == io::ErrorKind::Interrupted => continue,
                Err(error) => return Err(ReadError::Io(error)),
            };
            if buffer.is_empty() {
                return if line.is_empty() {
                    Ok(None)
                } else {
                    Err(ReadError::Io(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "connection closed mid-line",
                    )))
                };
            }
            let (chunk, complete) = match buffer.iter().position(|&byte| byte == b'\n') {
                Some(end) => (&buffer[..end], true),
                None => (buffer, false),
            };
            if line.len() + chunk.len() > max_bytes {
                return Err(ReadError::TooLong);
            }
            line.extend_from_slice(chunk);
            let consumed = chunk.len() + usize::from(complete);
            self.reader.consume(consumed);
            if complete {
                return Ok(Some(String::from_utf8_lossy(&line).into_owned()));
            }
        }
    }

    /// Sends `{"describe": true}` and returns the reply line.
    fn describe(&mut self, address: &str, options: &SocketOptions) -> Result<String, EvalError> {
        let connection_error =
            |reason: String| EvalError::Connection { address: address.to_string(), reason };
        self.send(r#"{"describe": true}"#).map_err(|e| connection_error(format!("sending describe: {e}")))?;
        match self.read_line(Instant::now() + options.timeout, options.max_line_bytes) {
            Ok(Some(line)) => Ok(line),
            Ok(None) => Err(connection_error("closed the connection instead of answering describe".into())),
            Err(ReadError::TimedOut) => Err(EvalError::Timeout {
                address: address.to_string(),
                seconds: options.timeout.as_secs_f64(),
            }),
            Err(ReadError::TooLong) => Err(EvalError::Protocol {
                address: address.to_string(),
                reason: format!("describe reply longer than {} bytes", options.max_line_bytes),
            }),
            Err(ReadError::Io(error)) => Err(connection_error(error.to_string())),
        }
    }
}

#[cfg(test)]
#[path = "socket_tests.rs"]
mod tests;

impl Evaluator for SocketEvaluator {
    fn name(&self) -> &str {
        "socket"
    }
    fn description(&self) -> &str {
        &self.description
    }
    fn parameters(&self) -> &[Parameter] {
        &self.space.parameters
    }
    fn goal(&self) -> Goal {
        self.space.goal
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        check_point(self.name(), self.dimension(), x)?;
        self.call(&[x]).pop().unwrap_or_else(|| Err(self.protocol_error("no reply")))
    }
    /// Sends every valid point in one batched request; invalid points fail locally.
    fn evaluate_batch(&self, points: &[Vec<f64>]) -> Vec<Result<f64, EvalError>> {
        let mut results: Vec<Result<f64, EvalError>> =
            points.iter().map(|x| check_point(self.name(), self.dimension(), x).map(|()| f64::NAN)).collect();
        let valid: Vec<usize> = (0..points.len()).filter(|&i| results[i].is_ok()).collect();
        if valid.is_empty() {
            return results;
        }
        let remote = self.call(&valid.iter().map(|&i| points[i].as_slice()).collect::<Vec<_>>());
        for (index, outcome) in valid.into_iter().zip(remote) {
            results[index] = outcome;
        }
        results
    }
}
