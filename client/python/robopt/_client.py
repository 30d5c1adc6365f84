"""`Client` (a connection to robopt-server) and `Study` (ask, tell, optimize)."""

import math
import os
import socket
import sys
import threading
import time
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import grpc

from . import _errors
from ._params import Parameter, from_proto
from ._trial import ParamValue, Recommendation, Trial
from .v1 import optimizer_pb2 as pb
from .v1 import optimizer_pb2_grpc as pb_grpc

_GOALS = {"minimize": pb.MINIMIZE, "maximize": pb.MAXIMIZE}
_STRATEGIES = {"ubo_boltz": pb.UBO_BOLTZ, "ubo": pb.UBO, "bo": pb.BO, "sobol": pb.SOBOL, "random": pb.RANDOM}
_PRESETS = {"robust": pb.PRESET_ROBUST, "paper": pb.PRESET_PAPER}
_STATES = {"PENDING": pb.PENDING, "COMPLETED": pb.COMPLETED, "FAILED": pb.FAILED, "STALE": pb.STALE}


class _BearerToken(grpc.AuthMetadataPlugin):
    def __init__(self, token: str):
        self._metadata = (("authorization", f"Bearer {token}"),)

    def __call__(self, context, callback):
        callback(self._metadata, None)


class Client:
    """A connection to a robopt server.

    `address` is `host:port`. `token` is the server's bearer token (`--auth-token`), if it
    has one. `tls=True` (or a `root_certificates` PEM, for a private CA) connects over TLS;
    without TLS a token is sent as call metadata in the clear, so use it on trusted networks
    only. Calls that fail raise the `robopt` exception named after their status code.
    """

    def __init__(
        self,
        address: str = "127.0.0.1:50051",
        token: Optional[str] = None,
        tls: bool = False,
        root_certificates: Optional[bytes] = None,
        timeout: float = 60.0,
    ):
        self.address = address
        self.timeout = timeout
        if tls or root_certificates is not None:
            credentials = grpc.ssl_channel_credentials(root_certificates=root_certificates)
            if token is not None:
                credentials = grpc.composite_channel_credentials(
                    credentials, grpc.metadata_call_credentials(_BearerToken(token))
                )
            self._channel = grpc.secure_channel(address, credentials)
            self._metadata = ()
        else:
            self._channel = grpc.insecure_channel(address)
            self._metadata = (("authorization", f"Bearer {token}"),) if token is not None else ()
        self._stub = pb_grpc.OptimizerStub(self._channel)

    def _call(self, method: str, request, timeout: Optional[float] = None):
        try:
            return getattr(self._stub, method)(
                request, timeout=timeout or self.timeout, metadata=self._metadata
            )
        except grpc.RpcError as error:
            raise _errors.from_rpc_error(error) from None

    def close(self) -> None:
        """Closes the connection."""
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def create_study(
        self,
        name: str,
        params: Sequence[Parameter],
        goal: str = "minimize",
        input_noise: Union[None, float, Sequence[float]] = None,
        strategy: str = "ubo_boltz",
        preset: Optional[str] = None,
        seed: Optional[int] = None,
        initial_trials: Optional[int] = None,
        lease_seconds: Optional[int] = None,
        **algorithm,
    ) -> "Study":
        """Creates a study, or returns the existing one of that name if its spec is the same
        (so a script can be re-run). `input_noise` is the standard deviation of the
        execution error as a fraction of each parameter's range: one value for every
        numeric parameter, or one per parameter. Other `AlgorithmConfig` fields (e.g.
        `refit_mode=pb.SYNCHRONOUS`) pass through as keywords."""
        config = pb.AlgorithmConfig(strategy=_choice("strategy", strategy, _STRATEGIES), **algorithm)
        if input_noise is not None:
            noise = [input_noise] if isinstance(input_noise, (int, float)) else list(input_noise)
            config.input_noise.extend(float(sigma) for sigma in noise)
        if preset is not None:
            config.preset = _choice("preset", preset, _PRESETS)
        if seed is not None:
            config.seed = seed
        if initial_trials is not None:
            config.initial_trials = initial_trials
        spec = pb.StudySpec(
            name=name,
            parameters=[p.to_proto() for p in params],
            goal=_choice("goal", goal, _GOALS),
            algorithm=config,
        )
        if lease_seconds is not None:
            spec.lease_seconds = lease_seconds
        return Study(self, self._call("CreateStudy", pb.CreateStudyRequest(spec=spec)))

    def study(self, name: str) -> "Study":
        """The study of that name (raises `NotFound`)."""
        return Study(self, self._call("GetStudy", pb.GetStudyRequest(name=name)))

    def studies(self) -> List["Study"]:
        """Every study on the server."""
        out, token = [], ""
        while True:
            page = self._call("ListStudies", pb.ListStudiesRequest(page_size=1000, page_token=token))
            out.extend(Study(self, study) for study in page.studies)
            token = page.next_page_token
            if not token:
                return out

    def delete_study(self, name: str) -> int:
        """Deletes a study and its trials; returns how many trials went with it."""
        return self._call("DeleteStudy", pb.DeleteStudyRequest(name=name)).deleted_trials


def _choice(field: str, value: str, allowed: Dict[str, int]) -> int:
    key = value.lower().replace("-", "_")
    if key not in allowed:
        raise _errors.InvalidArgument(f"{field} {value!r}: use one of {', '.join(allowed)}")
    return allowed[key]


def default_worker_id() -> str:
    """Host and process: stable for one process, distinct between workers."""
    return f"{socket.gethostname()}-{os.getpid()}"


class Study:
    """A study on the server: ask for trials, tell their outcomes, read the answer."""

    def __init__(self, client: Client, proto: pb.Study):
        self._client = client
        self._proto = proto
        self.name = proto.name
        self.params = [from_proto(p) for p in proto.spec.parameters]
        self._integers = frozenset(p.name for p in proto.spec.parameters if p.WhichOneof("kind") == "integer")
        self._categoricals = frozenset(
            p.name for p in proto.spec.parameters if p.WhichOneof("kind") == "categorical"
        )

    @property
    def spec(self) -> pb.StudySpec:
        """The stored spec, with every default the server filled in."""
        return self._proto.spec

    def __repr__(self) -> str:
        return f"Study({self.name!r}, params={[p.name for p in self.params]})"

    def _trial(self, proto: pb.Trial) -> Trial:
        return Trial.from_proto(proto, self._integers)

    def ask(self, worker_id: Optional[str] = None) -> Trial:
        """Leases the next trial to this worker (its parameters are `trial.params`). A
        worker that asks again without telling gets its unfinished trial back."""
        request = pb.SuggestRequest(study=self.name, worker_id=worker_id or default_worker_id(), count=1)
        return self._trial(self._client._call("Suggest", request).trials[0])

    def tell(
        self,
        trial: Union[Trial, int],
        value: Optional[float] = None,
        failure: Optional[str] = None,
        executed: Optional[Dict[str, float]] = None,
        metadata: Optional[Dict[str, str]] = None,
        retries: int = 5,
    ) -> Trial:
        """Reports a trial's outcome: its `value`, or `failure` (why the evaluation broke).
        `executed` gives the numeric parameters the robot really ran, when known: the
        model then sits where f was observed. A report is stored once; it is retried on
        transient errors (the server answers a retry with the stored outcome)."""
        if (value is None) == (failure is None):
            raise _errors.InvalidArgument("tell: give either value or failure")
        trial_id = trial.id if isinstance(trial, Trial) else int(trial)
        request = pb.ReportRequest(
            study=self.name,
            trial_id=trial_id,
            executed_parameters=executed or {},
            metadata=metadata or {},
        )
        if failure is not None:
            request.failure.reason = failure
        else:
            request.value = float(value)
        delay = 0.1
        for attempt in range(retries + 1):
            try:
                return self._trial(self._client._call("Report", request))
            except _errors.RoboptError as error:
                if error.code not in _errors.RETRYABLE or attempt == retries:
                    raise
                time.sleep(delay)
                delay = min(delay * 2, 5.0)
        raise AssertionError("unreachable")

    def heartbeat(self, trial: Union[Trial, int], worker_id: Optional[str] = None) -> Trial:
        """Renews a long evaluation's lease."""
        trial_id = trial.id if isinstance(trial, Trial) else int(trial)
        request = pb.HeartbeatRequest(study=self.name, trial_id=trial_id, worker_id=worker_id or default_worker_id())
        return self._trial(self._client._call("Heartbeat", request))

    def add_trials(self, trials: Iterable[Dict]) -> List[Trial]:
        """Adds trials evaluated elsewhere (warm start): each a dict with `params` (numeric
        and categorical values by name), `value`, and optionally `executed` (the numeric
        parameters really run) and `metadata`."""
        completed = []
        for item in trials:
            params = item["params"]
            completed.append(
                pb.CompletedTrial(
                    parameters={k: float(v) for k, v in params.items() if k not in self._categoricals},
                    categories={k: str(v) for k, v in params.items() if k in self._categoricals},
                    value=float(item["value"]),
                    metadata=item.get("metadata", {}),
                    executed_parameters={k: float(v) for k, v in item.get("executed", {}).items()},
                )
            )
        response = self._client._call("AddTrials", pb.AddTrialsRequest(study=self.name, trials=completed))
        return [self._trial(t) for t in response.trials]

    def trials(self, states: Optional[Sequence[str]] = None) -> List[Trial]:
        """Every trial, in id order; `states` (e.g. `["COMPLETED"]`) filters."""
        wanted = [_STATES[s.upper()] for s in states or []]
        out, token = [], ""
        while True:
            request = pb.ListTrialsRequest(study=self.name, states=wanted, page_size=1000, page_token=token)
            page = self._client._call("ListTrials", request)
            out.extend(self._trial(t) for t in page.trials)
            token = page.next_page_token
            if not token:
                return out

    def trials_dataframe(self):
        """The trials as a pandas DataFrame, one column per parameter (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as error:
            raise ImportError("trials_dataframe needs pandas: pip install pandas") from error
        rows = []
        for t in self.trials():
            row = {"id": t.id, "state": t.state, "value": t.value, "worker_id": t.worker_id}
            row.update({f"params_{k}": v for k, v in t.params.items()})
            row.update({"create_time": t.create_time, "complete_time": t.complete_time})
            rows.append(row)
        return pd.DataFrame(rows)

    def recommendation(self) -> Recommendation:
        """The current answer (raises `FailedPrecondition` before any trial completed)."""
        rec = self._client._call("GetRecommendation", pb.GetRecommendationRequest(study=self.name))
        return Recommendation.from_proto(rec, self._integers)

    def recommendation_history(self) -> List[Tuple[int, Recommendation]]:
        """`(completed_trials, recommendation)` after each model fit, oldest first: how the
        answer and its `robust_value` moved as trials completed. The server records one per
        fit, whether or not anyone asked then."""
        out, token = [], ""
        while True:
            request = pb.ListRecommendationsRequest(study=self.name, page_size=1000, page_token=token)
            page = self._client._call("ListRecommendations", request)
            out.extend(
                (s.completed_trials, Recommendation.from_proto(s.recommendation, self._integers))
                for s in page.snapshots
            )
            token = page.next_page_token
            if not token:
                return out

    def optimize(
        self,
        objective: Callable[[Dict[str, ParamValue]], float],
        n_trials: int,
        n_workers: int = 1,
        show_progress: bool = True,
        catch: Sequence[type] = (Exception,),
    ) -> None:
        """Runs `n_trials` evaluations of `objective(params) -> value` on `n_workers`
        threads, each an independent worker (ask, evaluate, tell), as a fleet would. An
        exception of a type in `catch` is told as a failure with its message; any other
        stops the run. Shows a progress line on stderr unless `show_progress=False`."""
        if n_trials < 0 or n_workers < 1:
            raise _errors.InvalidArgument("optimize: n_trials >= 0 and n_workers >= 1")
        lock = threading.Lock()
        state = {"started": 0, "done": 0, "best": math.inf if self._minimize() else -math.inf}
        errors: List[BaseException] = []
        progress = _Progress(n_trials, show_progress)
        base = default_worker_id()

        def work(slot: int) -> None:
            worker_id = f"{base}-{slot}"
            while True:
                with lock:
                    if errors or state["started"] >= n_trials:
                        return
                    state["started"] += 1
                trial = self.ask(worker_id)
                try:
                    value = float(objective(trial.params))
                except tuple(catch) as error:
                    self.tell(trial, failure=f"{type(error).__name__}: {error}"[:1000])
                    value = None
                except BaseException as error:
                    with lock:
                        errors.append(error)
                    self.tell(trial, failure=f"{type(error).__name__}: {error}"[:1000])
                    return
                if value is not None:
                    self.tell(trial, value=value)
                with lock:
                    state["done"] += 1
                    if value is not None:
                        better = value < state["best"] if self._minimize() else value > state["best"]
                        if better:
                            state["best"] = value
                    progress.update(state["done"], state["best"])

        threads = [threading.Thread(target=work, args=(slot,), daemon=True) for slot in range(n_workers)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        progress.close()
        if errors:
            raise errors[0]

    def _minimize(self) -> bool:
        return self._proto.spec.goal != pb.MAXIMIZE


class _Progress:
    """`done/total, best value` on one stderr line (tqdm when installed)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self._bar = total, enabled, None
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, unit="trial")
            except ImportError:
                pass

    def update(self, done: int, best: float) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.n = done
            self._bar.set_postfix(best=f"{best:.6g}")
        else:
            sys.stderr.write(f"\r{done}/{self.total} trials, best {best:.6g}")
            sys.stderr.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled:
            sys.stderr.write("\n")
