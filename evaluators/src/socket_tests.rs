//! Tests of the socket evaluator against small in-test TCP servers, well-behaved and not
//! (garbage, wrong ids, hang-ups, silence, over-long lines, NaN), in the manner of
//! mini-redis's frame-validation tests.

use super::*;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::AtomicUsize;
use std::sync::Arc;
use std::thread;

/// Starts a server on 127.0.0.1:0 that runs `handler(connection_index, stream)` on its own
/// thread for every accepted connection. Returns the address and the connection counter.
fn serve<F>(handler: F) -> (String, Arc<AtomicUsize>)
where
    F: Fn(usize, TcpStream) + Send + Sync + 'static,
{
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let connections = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&connections);
    let handler = Arc::new(handler);
    thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(stream) = stream else { return };
            let index = counter.fetch_add(1, Ordering::SeqCst);
            let handler = Arc::clone(&handler);
            thread::spawn(move || handler(index, stream));
        }
    });
    (address, connections)
}

/// Reads request lines from `stream` and answers each with `reply(request)`; `None` closes.
fn answer_lines(stream: TcpStream, mut reply: impl FnMut(&Value) -> Option<String>) {
    let mut writer = stream.try_clone().unwrap();
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { return };
        let request: Value = serde_json::from_str(&line).unwrap_or(Value::Null);
        match reply(&request) {
            Some(answer) => {
                if writer.write_all(format!("{answer}\n").as_bytes()).is_err() {
                    return;
                }
            }
            None => return,
        }
    }
}

/// The value a well-behaved test peer computes: the sum of the coordinates.
fn sum_of(request: &Value) -> f64 {
    request["x"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).sum()
}

/// A correct peer: sums, describes a 2-D space, answers batches as arrays in reverse order.
fn well_behaved(request: &Value) -> Option<String> {
    Some(match request {
        Value::Object(fields) if fields.contains_key("describe") => json!({
            "name": "sum2", "dim": 2, "lower": [-1.0, 0.0], "upper": [1.0, 5.0],
            "names": ["a", "b"], "goal": "maximize"
        })
        .to_string(),
        Value::Array(items) => Value::Array(
            items.iter().rev().map(|item| json!({"id": item["id"], "value": sum_of(item)})).collect(),
        )
        .to_string(),
        single => json!({"id": single["id"], "value": sum_of(single)}).to_string(),
    })
}

/// A 2-D space for evaluators built without `describe`.
fn plane() -> SocketSpace {
    SocketSpace {
        name: "plane".into(),
        parameters: vec![Parameter::new("a", -1.0, 1.0), Parameter::new("b", 0.0, 5.0)],
        goal: Goal::Minimize,
    }
}

/// Short timeouts so misbehaving peers fail the test quickly.
fn quick() -> SocketOptions {
    SocketOptions { timeout: Duration::from_millis(300), ..SocketOptions::default() }
}

#[test]
fn evaluates_points_and_batches_and_learns_the_space_from_describe() {
    let (address, connections) = serve(|_, stream| answer_lines(stream, well_behaved));
    let evaluator = SocketEvaluator::connect(&address, quick()).unwrap();
    assert_eq!(evaluator.name(), "socket");
    assert_eq!(evaluator.remote_name(), "sum2");
    assert_eq!(evaluator.dimension(), 2);
    assert_eq!(evaluator.goal(), Goal::Maximize);
    assert_eq!(evaluator.parameters()[1], Parameter::new("b", 0.0, 5.0));
    assert_eq!(evaluator.evaluate(&[0.25, 2.0]).unwrap(), 2.25);
    let batch = evaluator.evaluate_batch(&[vec![1.0, 1.0], vec![0.5, f64::NAN], vec![-1.0, 3.5], vec![0.0]]);
    assert_eq!(batch[0], Ok(2.0));
    assert!(matches!(batch[1], Err(EvalError::NonFinite { index: 1, .. })), "{:?}", batch[1]);
    assert_eq!(batch[2], Ok(2.5));
    assert!(matches!(batch[3], Err(EvalError::DimensionMismatch { .. })));
    // The describe connection is reused for everything that follows.
    for _ in 0..5 {
        evaluator.evaluate(&[0.0, 1.0]).unwrap();
    }
    assert_eq!(connections.load(Ordering::SeqCst), 1);
}

#[test]
fn batch_replies_on_separate_lines_in_any_order_are_matched_by_id() {
    let (address, _) = serve(|_, stream| {
        let mut writer = stream.try_clone().unwrap();
        for line in BufReader::new(stream).lines() {
            let request: Value = serde_json::from_str(&line.unwrap()).unwrap();
            let items = request.as_array().cloned().unwrap_or_else(|| vec![request.clone()]);
            for item in items.iter().rev() {
                writeln!(writer, "{}", json!({"id": item["id"], "value": sum_of(item)})).unwrap();
            }
        }
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let points: Vec<Vec<f64>> = (0..10).map(|i| vec![i as f64, 0.5]).collect();
    let values: Vec<f64> = evaluator.evaluate_batch(&points).into_iter().map(Result::unwrap).collect();
    assert_eq!(values, (0..10).map(|i| i as f64 + 0.5).collect::<Vec<_>>());
}

#[test]
fn garbage_reply_is_a_protocol_error_and_the_next_call_works_on_a_new_connection() {
    let (address, connections) = serve(|index, stream| {
        answer_lines(
            stream,
            |request| if index == 0 { Some("this is not json".into()) } else { well_behaved(request) },
        )
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert!(matches!(&err, EvalError::Protocol { reason, .. } if reason.contains("not JSON")), "{err}");
    assert_eq!(evaluator.evaluate(&[0.0, 1.0]), Ok(1.0));
    assert_eq!(connections.load(Ordering::SeqCst), 2);
}

#[test]
fn error_reply_is_a_remote_error_with_the_peers_message() {
    let (address, _) = serve(|_, stream| {
        answer_lines(stream, |request| {
            Some(json!({"id": request["id"], "error": "simulator exploded"}).to_string())
        })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert_eq!(err, EvalError::Remote { address: address.clone(), message: "simulator exploded".into() });
    assert!(err.to_string().contains("simulator exploded"));
}

#[test]
fn reply_for_an_id_never_sent_is_a_protocol_error() {
    let (address, _) = serve(|_, stream| {
        answer_lines(stream, |request| {
            Some(json!({"id": request["id"].as_u64().unwrap() + 1000, "value": 1.0}).to_string())
        })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert!(matches!(&err, EvalError::Protocol { reason, .. } if reason.contains("not asked")), "{err}");
}

#[test]
fn duplicate_reply_for_one_id_is_a_protocol_error() {
    let (address, _) = serve(|_, stream| {
        answer_lines(stream, |request| {
            let reply = json!({"id": request[0]["id"], "value": 1.0});
            Some(Value::Array(vec![reply.clone(), reply]).to_string())
        })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let results = evaluator.evaluate_batch(&[vec![0.0, 1.0], vec![0.0, 2.0]]);
    // The first reply was accepted before the duplicate revealed the peer as broken.
    assert_eq!(results[0], Ok(1.0));
    assert!(
        matches!(&results[1], Err(EvalError::Protocol { reason, .. }) if reason.contains("second reply"))
    );
}

#[test]
fn reply_without_an_id_fails_every_outstanding_request_with_its_message() {
    for reply in
        [json!({"error": "cannot parse request"}), json!({"id": null, "error": "cannot parse request"})]
    {
        let (address, _) = serve(move |_, stream| answer_lines(stream, |_| Some(reply.to_string())));
        let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
        let results = evaluator.evaluate_batch(&[vec![0.0, 1.0], vec![0.0, 2.0]]);
        for result in results {
            assert!(
                matches!(&result, Err(EvalError::Remote { message, .. }) if message == "cannot parse request")
            );
        }
    }
}

#[test]
fn hang_up_before_the_reply_is_retried_on_a_new_connection() {
    let (address, connections) = serve(|index, stream| {
        // The first connection reads the request and closes without answering.
        answer_lines(stream, |request| if index == 0 { None } else { well_behaved(request) })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    assert_eq!(evaluator.evaluate(&[0.5, 0.5]), Ok(1.0));
    assert_eq!(connections.load(Ordering::SeqCst), 2);
}

#[test]
fn hang_up_in_mid_line_is_retried_too() {
    let (address, _) = serve(|index, stream| {
        if index == 0 {
            let mut writer = stream.try_clone().unwrap();
            let mut line = String::new();
            BufReader::new(stream).read_line(&mut line).unwrap();
            writer.write_all(b"{\"id\": 1, \"val").unwrap();
            return;
        }
        answer_lines(stream, well_behaved)
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    assert_eq!(evaluator.evaluate(&[0.5, 0.25]), Ok(0.75));
}

#[test]
fn peer_that_always_hangs_up_fails_with_a_connection_error_after_the_retries() {
    let (address, connections) = serve(|_, stream| answer_lines(stream, |_| None));
    let options = SocketOptions { reconnect_attempts: 2, ..quick() };
    let evaluator = SocketEvaluator::with_space(&address, plane(), options);
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert!(matches!(&err, EvalError::Connection { reason, .. } if reason.contains("3 attempts")), "{err}");
    assert_eq!(connections.load(Ordering::SeqCst), 3);
}

#[test]
fn silent_peer_times_out_and_the_late_reply_does_not_leak_into_the_next_call() {
    let (address, _) = serve(|index, stream| {
        answer_lines(stream, |request| {
            if index == 0 {
                thread::sleep(Duration::from_millis(600));
            }
            well_behaved(request)
        })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert!(matches!(err, EvalError::Timeout { .. }), "{err}");
    assert!(err.to_string().contains("no reply within 0.3 s"), "{err}");
    // The timed-out connection was dropped, so this call cannot read the stale reply.
    assert_eq!(evaluator.evaluate(&[0.0, 2.0]), Ok(2.0));
}

#[test]
fn over_long_reply_line_is_a_protocol_error() {
    let (address, _) = serve(|_, stream| {
        let mut writer = stream.try_clone().unwrap();
        let mut line = String::new();
        BufReader::new(stream).read_line(&mut line).unwrap();
        let _ = writer.write_all(&vec![b'7'; 64 * 1024]);
        thread::sleep(Duration::from_millis(500));
    });
    let options = SocketOptions { max_line_bytes: 1024, ..quick() };
    let evaluator = SocketEvaluator::with_space(&address, plane(), options);
    let err = evaluator.evaluate(&[0.0, 1.0]).unwrap_err();
    assert!(
        matches!(&err, EvalError::Protocol { reason, .. } if reason.contains("longer than 1024")),
        "{err}"
    );
}

#[test]
fn python_nan_and_non_numeric_values_are_failures_not_values() {
    let (address, _) = serve(|_, stream| {
        answer_lines(stream, |request| {
            let id = request["id"].as_u64().unwrap();
            Some(match id % 3 {
                0 => format!("{{\"id\": {id}, \"value\": NaN}}"),
                1 => format!("{{\"id\": {id}, \"value\": \"12\"}}"),
                _ => format!("{{\"id\": {id}}}"),
            })
        })
    });
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    let mut seen = [false; 3];
    for _ in 0..3 {
        match evaluator.evaluate(&[0.0, 1.0]).unwrap_err() {
            EvalError::Undefined { reason, .. } if reason.contains("non-finite") => seen[0] = true,
            EvalError::Protocol { reason, .. } if reason.contains("not a number") => seen[1] = true,
            EvalError::Protocol { reason, .. } if reason.contains("neither") => seen[2] = true,
            other => panic!("unexpected {other}"),
        }
    }
    assert_eq!(seen, [true; 3]);
}

#[test]
fn refused_connection_is_a_connection_error() {
    let address = {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        listener.local_addr().unwrap().to_string()
    };
    let err = SocketEvaluator::connect(&address, quick()).unwrap_err();
    assert!(
        matches!(&err, EvalError::Connection { reason, .. } if reason.contains("cannot connect")),
        "{err}"
    );
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    assert!(matches!(evaluator.evaluate(&[0.0, 1.0]), Err(EvalError::Connection { .. })));
    assert!(matches!(
        SocketEvaluator::connect("not an address", quick()),
        Err(EvalError::Connection { reason, .. }) if reason.contains("resolve")
    ));
}

#[test]
fn bad_points_fail_locally_without_contacting_the_peer() {
    let (address, connections) = serve(|_, stream| answer_lines(stream, well_behaved));
    let evaluator = SocketEvaluator::with_space(&address, plane(), quick());
    assert!(matches!(evaluator.evaluate(&[0.0]), Err(EvalError::DimensionMismatch { .. })));
    assert!(matches!(evaluator.evaluate(&[f64::INFINITY, 0.0]), Err(EvalError::NonFinite { .. })));
    assert_eq!(evaluator.evaluate_batch(&[vec![1.0]]).len(), 1);
    assert_eq!(connections.load(Ordering::SeqCst), 0);
}

#[test]
fn concurrent_callers_each_get_their_own_value() {
    let (address, connections) = serve(|_, stream| answer_lines(stream, well_behaved));
    let evaluator = Arc::new(SocketEvaluator::with_space(&address, plane(), quick()));
    let handles: Vec<_> = (0..4)
        .map(|thread_index| {
            let evaluator = Arc::clone(&evaluator);
            thread::spawn(move || {
                for i in 0..25 {
                    let value = evaluator.evaluate(&[thread_index as f64, i as f64]).unwrap();
                    assert_eq!(value, (thread_index + i) as f64);
                }
            })
        })
        .collect();
    for handle in handles {
        handle.join().unwrap();
    }
    assert!(connections.load(Ordering::SeqCst) <= 4);
}

#[test]
fn describe_reply_problems_are_all_listed_in_one_config_error() {
    let err = SocketSpace::from_json(
        r#"{"name": "x", "dim": 2, "lower": [0, 1], "upper": [1], "names": ["a", "9b"], "goal": "up"}"#,
    )
    .unwrap_err();
    let message = err.to_string();
    for fragment in ["need 2 entries", "\"9b\"", "\"up\""] {
        assert!(message.contains(fragment), "{message} lacks {fragment}");
    }
    let err = SocketSpace::from_json(r#"{"dim": 1, "lower": [2], "upper": [1]}"#).unwrap_err();
    assert!(err.to_string().contains("min must be less than max, got [2, 1]"), "{err}");
    assert!(SocketSpace::from_json("not json").is_err());
    // An absurd `dim` is refused before it sizes anything (no names given: they would be
    // generated from it).
    for dim in ["0", "1001", "1000000000000"] {
        let reply = format!(r#"{{"dim": {dim}, "lower": [0], "upper": [1]}}"#);
        let err = SocketSpace::from_json(&reply).unwrap_err();
        assert!(err.to_string().contains("`dim` must be 1 to 1000"), "{err}");
    }
    assert!(matches!(
        SocketSpace::from_json(r#"{"dim": 1, "lower": [0], "upper": [1], "error": "busy"}"#),
        Err(EvalError::Config(message)) if message.contains("busy")
    ));
    // Defaults: names x1..xd, goal minimize.
    let space = SocketSpace::from_json(r#"{"dim": 2, "lower": [0, 0], "upper": [1, 2]}"#).unwrap();
    assert_eq!(space.parameters[1], Parameter::new("x2", 0.0, 2.0));
    assert_eq!(space.goal, Goal::Minimize);
}

#[test]
fn describe_answered_with_garbage_or_silence_fails_cleanly() {
    let (address, _) = serve(|_, stream| answer_lines(stream, |_| Some("[1, 2".into())));
    assert!(matches!(SocketEvaluator::connect(&address, quick()), Err(EvalError::Config(_))));
    let (address, _) = serve(|_, stream| {
        let _keep_open = stream;
        thread::sleep(Duration::from_millis(600));
    });
    assert!(matches!(SocketEvaluator::connect(&address, quick()), Err(EvalError::Timeout { .. })));
}

#[test]
fn an_evaluator_description_reads_back_as_a_socket_space() {
    let infos = robopt_benchmarks::EvaluatorInfo::all();
    let value: serde_json::Value =
        serde_json::from_str(&robopt_benchmarks::info::to_json(&infos)).expect("json");
    let gm = value.as_array().expect("array").iter().find(|e| e["name"] == "gm").expect("gm");
    let space = SocketSpace::from_json(&gm.to_string()).expect("a socket space");
    assert_eq!(space.parameters.len(), 2);
}
