#!/usr/bin/env python3
"""robopt from Python: a study run end to end over plain gRPC.

Creates a SOBOL study on a 2-D quadratic, runs the worker loop (Suggest -> evaluate ->
Report) for a number of trials, prints the recommendation, and checks it against what was
reported. Exits non-zero on any failure, so CI can run it against a real server:

    pip install -r client/python/requirements.txt
    robopt-server --listen 127.0.0.1:50051 --data-dir /tmp/robopt-data &
    python3 client/python/example.py --server 127.0.0.1:50051

It uses only the gRPC stubs the robopt package ships (robopt/v1/, generated from
proto/robopt/v1/optimizer.proto and checked against it by the package's tests), not the
package's wrapper: any gRPC client in any language works the same way. For the ask-and-tell
API, see docs/python.md.
"""

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def quadratic(x: float, y: float) -> float:
    """The objective: minimum 0 at (0.3, -0.2)."""
    return (x - 0.3) ** 2 + 2.0 * (y + 0.2) ** 2


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", default="127.0.0.1:50051", help="host:port of robopt-server")
    parser.add_argument("--study", default=None, help="study name (default: a fresh name per run)")
    parser.add_argument("--trials", type=int, default=20, help="number of Suggest/Report rounds")
    parser.add_argument("--token-file", default=None, help="bearer token file, if the server uses auth")
    parser.add_argument("--tls-ca", default=None, help="CA certificate (PEM) for a TLS server")
    parser.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for the server")
    return parser.parse_args()


def main() -> int:
    args = parse_args()
    # The stubs the robopt package ships (generated from the .proto by generate_stubs.py).
    sys.path.insert(0, str(HERE))
    import grpc
    from robopt.v1 import optimizer_pb2 as pb
    from robopt.v1 import optimizer_pb2_grpc as pb_grpc

    if args.tls_ca:
        credentials = grpc.ssl_channel_credentials(root_certificates=Path(args.tls_ca).read_bytes())
        channel = grpc.secure_channel(args.server, credentials)
    else:
        channel = grpc.insecure_channel(args.server)
    metadata = ()
    if args.token_file:
        metadata = (("authorization", "Bearer " + Path(args.token_file).read_text().strip()),)

    try:
        # Waits (with gRPC's own reconnect backoff) for a server that is still starting.
        grpc.channel_ready_future(channel).result(timeout=args.connect_timeout)
    except grpc.FutureTimeoutError:
        print(f"example.py: UNAVAILABLE: no server at {args.server} after {args.connect_timeout} s", file=sys.stderr)
        return 2
    stub = pb_grpc.OptimizerStub(channel)

    name = args.study or f"python-example-{int(time.time())}-{os.getpid()}"
    spec = pb.StudySpec(
        name=name,
        parameters=[
            pb.ParameterSpec(name="x", double=pb.DoubleRange(min=-1.0, max=1.0)),
            pb.ParameterSpec(name="y", double=pb.DoubleRange(min=-1.0, max=1.0)),
        ],
        goal=pb.MINIMIZE,
        algorithm=pb.AlgorithmConfig(strategy=pb.SOBOL, seed=0),
    )
    try:
        study = stub.CreateStudy(pb.CreateStudyRequest(spec=spec), metadata=metadata)
        print(f"study {study.name}: {len(study.spec.parameters)} parameters, "
              f"strategy {pb.Strategy.Name(study.spec.algorithm.strategy)}")

        for _ in range(args.trials):
            suggestion = stub.Suggest(pb.SuggestRequest(study=name, worker_id="python-example", count=1),
                                      metadata=metadata)
            if len(suggestion.trials) != 1:
                raise RuntimeError(f"asked for 1 trial, got {len(suggestion.trials)}")
            trial = suggestion.trials[0]
            x, y = trial.parameters["x"], trial.parameters["y"]
            value = quadratic(x, y)
            reported = stub.Report(pb.ReportRequest(study=name, trial_id=trial.id, value=value), metadata=metadata)
            if reported.state != pb.COMPLETED:
                raise RuntimeError(f"trial {trial.id} is {pb.TrialState.Name(reported.state)} after its report")
            print(f"trial {trial.id:3d}: x={x:+.4f} y={y:+.4f} -> {value:.6f}")

        completed = []
        token = ""
        while True:
            page = stub.ListTrials(pb.ListTrialsRequest(study=name, states=[pb.COMPLETED], page_token=token),
                                   metadata=metadata)
            completed.extend(page.trials)
            token = page.next_page_token
            if not token:
                break
        recommendation = stub.GetRecommendation(pb.GetRecommendationRequest(study=name), metadata=metadata)
    except grpc.RpcError as error:
        print(f"example.py: {error.code().name}: {error.details()}", file=sys.stderr)
        return 2

    print(f"recommendation: trial {recommendation.trial_id} ({recommendation.method}) "
          f"x={recommendation.parameters['x']:+.4f} y={recommendation.parameters['y']:+.4f} "
          f"observed {recommendation.observed_value:.6f}")

    # SOBOL has no model, so its answer must be the best trial actually observed.
    best = min(completed, key=lambda t: t.value)
    if len(completed) < args.trials:
        print(f"example.py: expected at least {args.trials} completed trials, found {len(completed)}", file=sys.stderr)
        return 1
    if recommendation.trial_id != best.id or recommendation.observed_value != best.value:
        print(f"example.py: recommendation {recommendation.trial_id} ({recommendation.observed_value}) is not "
              f"the best observed trial {best.id} ({best.value})", file=sys.stderr)
        return 1
    if abs(recommendation.observed_value - quadratic(recommendation.parameters["x"], recommendation.parameters["y"])) > 1e-12:
        print("example.py: the recommended parameters do not reproduce the observed value", file=sys.stderr)
        return 1
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
