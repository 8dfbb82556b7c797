"""ctr-jax: a differentiable simulator for continuum robots, in JAX."""

import importlib.metadata

from . import _lie as lie, io as io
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
from ._schema import RobotFileError as RobotFileError
from .io import load_robot as load_robot
from .models.rod import Rod as Rod
from .plot import plot_solution as plot_solution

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
    "io",
    "load_robot",
    "plot_solution",
    "RobotFileError",
    "lie",
    "solve",
]
