"""Trials and recommendations as plain Python values: `params` merges the numeric parameters
(ints as int) and the categorical ones (by value name) into one dict, as Optuna's do."""

from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Dict, Optional, Union

from .v1 import optimizer_pb2 as pb

ParamValue = Union[float, int, str]

_STATE_NAMES = {
    pb.PENDING: "PENDING",
    pb.COMPLETED: "COMPLETED",
    pb.FAILED: "FAILED",
    pb.STALE: "STALE",
}

_MODEL_INPUT_NAMES = {
    pb.MODEL_INPUT_INTENDED: "intended",
    pb.MODEL_INPUT_EXECUTED: "executed",
}


def _params(parameters, categories, integer_names) -> Dict[str, ParamValue]:
    out: Dict[str, ParamValue] = {}
    for name, value in parameters.items():
        out[name] = int(value) if name in integer_names else value
    out.update(categories)
    return out


def _time(timestamp) -> Optional[datetime]:
    if timestamp is None or (timestamp.seconds == 0 and timestamp.nanos == 0):
        return None
    return timestamp.ToDatetime(tzinfo=timezone.utc)


@dataclass
class Trial:
    """One evaluation: what to run (`params`) and, once told, how it went. `model_input` says
    where the study's model placed a COMPLETED trial: "executed" (at `executed_params`, where
    the value is exact), "intended" (at `params`, where the value is a noisy sample of the
    outcome under the input noise), or "" (not COMPLETED, or no model)."""

    id: int
    study: str
    state: str
    params: Dict[str, ParamValue]
    value: Optional[float] = None
    failure_reason: str = ""
    worker_id: str = ""
    create_time: Optional[datetime] = None
    complete_time: Optional[datetime] = None
    lease_expire_time: Optional[datetime] = None
    executed_params: Dict[str, float] = field(default_factory=dict)
    metadata: Dict[str, str] = field(default_factory=dict)
    model_input: str = ""

    @classmethod
    def from_proto(cls, trial: pb.Trial, integer_names=frozenset()) -> "Trial":
        return cls(
            id=trial.id,
            study=trial.study,
            state=_STATE_NAMES.get(trial.state, "UNSPECIFIED"),
            params=_params(trial.parameters, trial.categories, integer_names),
            value=trial.value if trial.HasField("value") else None,
            failure_reason=trial.failure_reason,
            worker_id=trial.worker_id,
            create_time=_time(trial.create_time if trial.HasField("create_time") else None),
            complete_time=_time(trial.complete_time if trial.HasField("complete_time") else None),
            lease_expire_time=_time(trial.lease_expire_time if trial.HasField("lease_expire_time") else None),
            executed_params=dict(trial.executed_parameters),
            metadata=dict(trial.metadata),
            model_input=_MODEL_INPUT_NAMES.get(trial.model_input, ""),
        )


@dataclass
class Recommendation:
    """The study's current answer: the trial whose parameters are expected to do best when
    executed imprecisely. `robust_value` is the model's estimate of the outcome under the
    input noise and `robust_std_dev` how sure it is (both None when no model backs it)."""

    trial_id: int
    params: Dict[str, ParamValue]
    observed_value: float
    robust_value: Optional[float]
    robust_std_dev: Optional[float]
    method: str

    @classmethod
    def from_proto(cls, rec: pb.Recommendation, integer_names=frozenset()) -> "Recommendation":
        return cls(
            trial_id=rec.trial_id,
            params=_params(rec.parameters, rec.categories, integer_names),
            observed_value=rec.observed_value,
            robust_value=rec.robust_value if rec.HasField("robust_value") else None,
            robust_std_dev=rec.robust_std_dev if rec.HasField("robust_std_dev") else None,
            method=rec.method,
        )
