"""The search space, typed: `Float`, `Int` and `Categorical`, as Optuna users write them."""

from dataclasses import dataclass
from typing import Sequence, Union

from .v1 import optimizer_pb2 as pb


@dataclass(frozen=True)
class Float:
    """A continuous parameter in [low, high]; `log=True` searches it on a log scale (needs
    low > 0), the right scale for gains and learning rates."""

    name: str
    low: float
    high: float
    log: bool = False

    def to_proto(self) -> pb.ParameterSpec:
        scale = pb.LOG if self.log else pb.LINEAR
        return pb.ParameterSpec(
            name=self.name, double=pb.DoubleRange(min=float(self.low), max=float(self.high), scale=scale)
        )


@dataclass(frozen=True)
class Int:
    """An integer parameter in [low, high], both included."""

    name: str
    low: int
    high: int

    def to_proto(self) -> pb.ParameterSpec:
        return pb.ParameterSpec(name=self.name, integer=pb.IntegerRange(min=float(self.low), max=float(self.high)))


@dataclass(frozen=True)
class Categorical:
    """One of a few named values (a gait, a controller type). Input noise never applies to
    it."""

    name: str
    choices: Sequence[str]

    def to_proto(self) -> pb.ParameterSpec:
        return pb.ParameterSpec(name=self.name, categorical=pb.CategoricalSpec(values=[str(c) for c in self.choices]))


Parameter = Union[Float, Int, Categorical]


def from_proto(spec: pb.ParameterSpec) -> Parameter:
    """The typed parameter of a stored spec."""
    kind = spec.WhichOneof("kind")
    if kind == "double":
        return Float(spec.name, spec.double.min, spec.double.max, log=spec.double.scale == pb.LOG)
    if kind == "integer":
        return Int(spec.name, int(spec.integer.min), int(spec.integer.max))
    return Categorical(spec.name, tuple(spec.categorical.values))
