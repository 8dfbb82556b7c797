"""ctr-jax: a differentiable simulator for continuum robots, in JAX."""

import importlib.metadata

from . import _lie as lie
from . import _xla
from . import analytic as analytic
from . import calibration as calibration
from . import control as control
from . import equilibria as equilibria
from . import io as io
from . import sensing as sensing
from . import workspace as workspace
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._core.batch import BatchSolution as BatchSolution
from ._core.batch import solve_batch as solve_batch
from ._core.integrate import RK4 as RK4
from ._core.integrate import AbstractIntegrator as AbstractIntegrator
from ._core.integrate import Adaptive as Adaptive
from ._core.integrate import FixedStep as FixedStep
from ._core.integrate import ModelDefault as ModelDefault
from ._core.integrate import integrate as integrate
from ._core.problem import AbstractRobotModel as AbstractRobotModel
from ._core.problem import Segment as Segment
from ._core.shooting import Newton as Newton
from ._core.solve import Solution as Solution
from ._core.solve import solve as solve
from ._load import Load as Load
from ._schema import RobotFileError as RobotFileError
from .equilibria import find_equilibria as find_equilibria
from .equilibria import follow_path as follow_path
from .io import load_robot as load_robot
from .jacobians import Jacobians as Jacobians
from .jacobians import jacobian_json as jacobian_json
from .jacobians import jacobians as jacobians
from .models.concentric import AbstractConcentricTubeRobot as AbstractConcentricTubeRobot
from .models.concentric import ConcentricTubeRobot as ConcentricTubeRobot
from .models.concentric import ConstantPrecurvature as ConstantPrecurvature
from .models.concentric import LoadedConcentricTubeRobot as LoadedConcentricTubeRobot
from .models.concentric import PolynomialPrecurvature as PolynomialPrecurvature
from .models.concentric import TabulatedPrecurvature as TabulatedPrecurvature
from .models.concentric import Tube as Tube
from .models.concentric import make_robot as concentric_tube_robot
from .models.rod import Rod as Rod
from .models.tendon import TendonRobot as TendonRobot
from .models.tendon_routes import AbstractRoute as AbstractRoute
from .models.tendon_routes import HelicalRoute as HelicalRoute
from .models.tendon_routes import PolynomialAngleRoute as PolynomialAngleRoute
from .models.tendon_routes import StraightRoute as StraightRoute
from .models.tendon_routes import TabulatedRoute as TabulatedRoute
from .plot import plot_solution as plot_solution
from .realtime import RealtimeResult as RealtimeResult
from .realtime import realtime_solver as realtime_solver

# Before any computation starts JAX's CPU backend (importing computes nothing).
_xla.configure()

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
    "BatchSolution",
    "ConcentricTubeRobot",
    "ConstantPrecurvature",
    "FixedStep",
    "HelicalRoute",
    "Jacobians",
    "Load",
    "LoadedConcentricTubeRobot",
    "ModelDefault",
    "Newton",
    "PolynomialAngleRoute",
    "PolynomialPrecurvature",
    "RK4",
    "RealtimeResult",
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
    "control",
    "concentric_tube_robot",
    "enable_compilation_cache",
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
    "realtime_solver",
    "solve",
    "solve_batch",
    "workspace",
]
