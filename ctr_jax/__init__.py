"""ctr-jax: a differentiable simulator for continuum robots, in JAX."""

import importlib.metadata

from . import _lie as lie
from ._core.integrate import (
    AbstractIntegrator as AbstractIntegrator,
    Adaptive as Adaptive,
    FixedStep as FixedStep,
    RK4 as RK4,
    integrate as integrate,
)
from ._core.problem import AbstractRobotModel as AbstractRobotModel, Segment as Segment
from ._core.shooting import Newton as Newton
from ._core.solve import Solution as Solution, solve as solve
from ._load import Load as Load
from .models.rod import Rod as Rod

try:
    __version__ = importlib.metadata.version("ctr_jax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"

__all__ = [
    "AbstractIntegrator",
    "AbstractRobotModel",
    "Adaptive",
    "FixedStep",
    "Load",
    "Newton",
    "RK4",
    "Rod",
    "Segment",
    "Solution",
    "integrate",
    "lie",
    "solve",
]
