"""ctr-jax: a differentiable simulator for continuum robots, in JAX."""

import importlib.metadata

from . import (
    _lie as lie,
    analytic as analytic,
    calibration as calibration,
    equilibria as equilibria,
    io as io,
    workspace as workspace,
)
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
from .equilibria import find_equilibria as find_equilibria, follow_path as follow_path
from .jacobians import (
    Jacobians as Jacobians,
    jacobian_json as jacobian_json,
    jacobians as jacobians,
)
from .models.concentric import (
    AbstractConcentricTubeRobot as AbstractConcentricTubeRobot,
    ConcentricTubeRobot as ConcentricTubeRobot,
    ConstantPrecurvature as ConstantPrecurvature,
    LoadedConcentricTubeRobot as LoadedConcentricTubeRobot,
    PolynomialPrecurvature as PolynomialPrecurvature,
    TabulatedPrecurvature as TabulatedPrecurvature,
    Tube as Tube,
    make_robot as concentric_tube_robot,
)
from .models.rod import Rod as Rod
from .models.tendon import TendonRobot as TendonRobot
from .models.tendon_routes import (
    AbstractRoute as AbstractRoute,
    HelicalRoute as HelicalRoute,
    PolynomialAngleRoute as PolynomialAngleRoute,
    StraightRoute as StraightRoute,
    TabulatedRoute as TabulatedRoute,
)
from .plot import plot_solution as plot_solution

try:
    __version__ = importlib.metadata.version("ctr_jax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"

__all__ = [
    "AbstractConcentricTubeRobot",
    "AbstractIntegrator",
    "AbstractRobotModel",
    "AbstractRoute",
    "Adaptive",
    "ConcentricTubeRobot",
    "ConstantPrecurvature",
    "FixedStep",
    "HelicalRoute",
    "Jacobians",
    "Load",
    "LoadedConcentricTubeRobot",
    "Newton",
    "PolynomialAngleRoute",
    "PolynomialPrecurvature",
    "RK4",
    "RobotFileError",
    "Rod",
    "Segment",
    "Solution",
    "StraightRoute",
    "TabulatedPrecurvature",
    "TabulatedRoute",
    "TendonRobot",
    "Tube",
    "analytic",
    "calibration",
    "concentric_tube_robot",
    "equilibria",
    "find_equilibria",
    "follow_path",
    "integrate",
    "io",
    "jacobian_json",
    "jacobians",
    "lie",
    "load_robot",
    "plot_solution",
    "solve",
    "workspace",
]
