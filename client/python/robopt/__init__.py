"""robopt for Python: robust Bayesian optimization as a service, with an ask-and-tell API.

    import robopt

    client = robopt.Client("127.0.0.1:50051")
    study = client.create_study(
        "arm", [robopt.Float("kp", 0.1, 10, log=True), robopt.Int("steps", 1, 5)],
        input_noise=0.02,
    )
    study.optimize(lambda p: (p["kp"] - 2) ** 2 + p["steps"], n_trials=30, n_workers=2)
    print(study.recommendation().params)

Underneath are the service's leases and idempotent reports: `ask` leases a trial to this
worker, `tell` reports it once (a retried report after a lost reply is answered with the
stored outcome, never counted twice), and a crashed worker's trial comes back to the pool
when its lease ends. The gRPC stubs (`robopt.v1`) are generated from the service's .proto
and can be used directly.
"""

from ._client import Client, Study
from ._errors import (
    AlreadyExists,
    Cancelled,
    DeadlineExceeded,
    FailedPrecondition,
    Internal,
    InvalidArgument,
    NotFound,
    PermissionDenied,
    ResourceExhausted,
    RoboptError,
    Unauthenticated,
    Unavailable,
    Unimplemented,
)
from ._params import Categorical, Float, Int
from ._trial import Recommendation, Trial

__all__ = [
    "AlreadyExists",
    "Cancelled",
    "Categorical",
    "Client",
    "DeadlineExceeded",
    "FailedPrecondition",
    "Float",
    "Int",
    "Internal",
    "InvalidArgument",
    "NotFound",
    "PermissionDenied",
    "Recommendation",
    "ResourceExhausted",
    "RoboptError",
    "Study",
    "Trial",
    "Unauthenticated",
    "Unavailable",
    "Unimplemented",
]

__version__ = "0.1.0"
