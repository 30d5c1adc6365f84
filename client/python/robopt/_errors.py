"""Errors as Python exceptions named after their gRPC status codes.

The code is the service's contract (NOT_FOUND, ALREADY_EXISTS, INVALID_ARGUMENT, ...), so
each has its own class to catch; the message is the server's, which says what to fix.
"""

import grpc


class RoboptError(Exception):
    """A call to the service failed. `code` is the gRPC status code, `message` the
    server's explanation of what to fix."""

    code = grpc.StatusCode.UNKNOWN

    def __init__(self, message: str, code: "grpc.StatusCode | None" = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code

    def __str__(self) -> str:
        return f"{self.code.name}: {self.message}"


class InvalidArgument(RoboptError):
    """The request is malformed (a bad spec, an unknown parameter, a NaN value)."""

    code = grpc.StatusCode.INVALID_ARGUMENT


class NotFound(RoboptError):
    """No such study or trial."""

    code = grpc.StatusCode.NOT_FOUND


class AlreadyExists(RoboptError):
    """A study of that name exists with another spec, or a trial already has another
    outcome."""

    code = grpc.StatusCode.ALREADY_EXISTS


class FailedPrecondition(RoboptError):
    """Not valid in the current state, e.g. a report for a trial whose lease went to
    another worker."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class ResourceExhausted(RoboptError):
    """A server limit was hit."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class Unavailable(RoboptError):
    """The server cannot be reached or is shutting down; worth retrying."""

    code = grpc.StatusCode.UNAVAILABLE


class DeadlineExceeded(RoboptError):
    """The call took longer than its deadline."""

    code = grpc.StatusCode.DEADLINE_EXCEEDED


class Unauthenticated(RoboptError):
    """The server wants a bearer token (`Client(..., token=...)`) and got none or a wrong
    one."""

    code = grpc.StatusCode.UNAUTHENTICATED


class PermissionDenied(RoboptError):
    """Authenticated but not allowed."""

    code = grpc.StatusCode.PERMISSION_DENIED


class Unimplemented(RoboptError):
    """The server does not have this call (an older server)."""

    code = grpc.StatusCode.UNIMPLEMENTED


class Internal(RoboptError):
    """The server failed; its log has the details."""

    code = grpc.StatusCode.INTERNAL


class Cancelled(RoboptError):
    """The call was cancelled."""

    code = grpc.StatusCode.CANCELLED


_BY_CODE = {
    cls.code: cls
    for cls in (
        InvalidArgument,
        NotFound,
        AlreadyExists,
        FailedPrecondition,
        ResourceExhausted,
        Unavailable,
        DeadlineExceeded,
        Unauthenticated,
        PermissionDenied,
        Unimplemented,
        Internal,
        Cancelled,
    )
}


def from_rpc_error(error: grpc.RpcError) -> RoboptError:
    """The exception for a failed call, by its status code."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = error.details() if hasattr(error, "details") else str(error)
    cls = _BY_CODE.get(code, RoboptError)
    return cls(details or code.name, code)


#: Codes after which a report is safe and useful to send again: the service stores a report
#: once, so a retry after a lost reply is answered with the stored outcome.
RETRYABLE = (
    grpc.StatusCode.UNAVAILABLE,
    grpc.StatusCode.DEADLINE_EXCEEDED,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
    grpc.StatusCode.UNKNOWN,
    grpc.StatusCode.INTERNAL,
)
