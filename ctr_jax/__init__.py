"""ctr-jax: a differentiable simulator for continuum robots, in JAX."""

import importlib
import importlib.metadata

from . import _xla

# Before anything starts JAX's backends (this module does not import JAX).
_xla.configure()

try:
    __version__ = importlib.metadata.version("ctr_jax")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0"

# The public names are imported on first use (PEP 562), so that `import ctr_jax` and the
# command line's `--help` do not pay for importing JAX.
_SUBMODULES = frozenset(
    {"analytic", "calibration", "control", "dynamics", "equilibria", "io", "lie",
     "robot_files", "sensing", "stability", "workspace"}
)
_ATTRIBUTES = {
    "enable_compilation_cache": ("._cache", "enable_compilation_cache"),
    "BatchSolution": ("._core.batch", "BatchSolution"),
    "solve_batch": ("._core.batch", "solve_batch"),
    "RK4": ("._core.integrate", "RK4"),
    "AbstractIntegrator": ("._core.integrate", "AbstractIntegrator"),
    "Adaptive": ("._core.integrate", "Adaptive"),
    "FixedStep": ("._core.integrate", "FixedStep"),
    "ModelDefault": ("._core.integrate", "ModelDefault"),
    "integrate": ("._core.integrate", "integrate"),
    "AbstractRobotModel": ("._core.problem", "AbstractRobotModel"),
    "Event": ("._core.problem", "Event"),
    "Segment": ("._core.problem", "Segment"),
    "StateLayout": ("._core.state", "StateLayout"),
    "AbstractShootingSolver": ("._core.shooting", "AbstractShootingSolver"),
    "Newton": ("._core.shooting", "Newton"),
    "PropagatedNewton": ("._core.sensitivity", "PropagatedNewton"),
    "MultipleShooting": ("._core.multiple_shooting", "MultipleShooting"),
    "Result": ("._core.shooting", "Result"),
    "Solution": ("._core.solve", "Solution"),
    "solve": ("._core.solve", "solve"),
    "check_inputs": ("._core.solve", "check_inputs"),
    "Load": ("._load", "Load"),
    "RobotFileError": (".robot_files", "RobotFileError"),
    "find_equilibria": (".equilibria", "find_equilibria"),
    "follow_path": (".equilibria", "follow_path"),
    "load_robot": (".robot_files", "load_robot"),
    "Jacobians": ("._jacobians", "Jacobians"),
    "AbstractJacobianMethod": ("._jacobians", "AbstractJacobianMethod"),
    "BVPFiniteDifference": ("._jacobians", "BVPFiniteDifference"),
    "ForwardAutodiff": ("._jacobians", "ForwardAutodiff"),
    "IVPFiniteDifference": ("._jacobians", "IVPFiniteDifference"),
    "Propagation": ("._jacobians", "Propagation"),
    "jacobian_json": ("._jacobians", "jacobian_json"),
    "jacobians": ("._jacobians", "jacobians"),
    "work_conjugate_compliance": ("._jacobians", "work_conjugate_compliance"),
    "AbstractConcentricTubeRobot": (".models.concentric", "AbstractConcentricTubeRobot"),
    "ConcentricTubeRobot": (".models.concentric", "ConcentricTubeRobot"),
    "ConstantPrecurvature": (".models.concentric", "ConstantPrecurvature"),
    "LoadedConcentricTubeRobot": (".models.concentric", "LoadedConcentricTubeRobot"),
    "PolynomialPrecurvature": (".models.concentric", "PolynomialPrecurvature"),
    "TabulatedPrecurvature": (".models.concentric", "TabulatedPrecurvature"),
    "Tube": (".models.concentric", "Tube"),
    "concentric_tube_robot": (".models.concentric", "concentric_tube_robot"),
    "ConcentricTendonRobot": (".models.concentric_tendon", "ConcentricTendonRobot"),
    "ActuationSpec": ("._core.actuation", "ActuationSpec"),
    "ActuatorGroup": ("._core.actuation", "ActuatorGroup"),
    "Rod": (".models.rod", "Rod"),
    "TendonRobot": (".models.tendon", "TendonRobot"),
    "AbstractRoute": (".models.tendon_routes", "AbstractRoute"),
    "HelicalRoute": (".models.tendon_routes", "HelicalRoute"),
    "PolynomialAngleRoute": (".models.tendon_routes", "PolynomialAngleRoute"),
    "StraightRoute": (".models.tendon_routes", "StraightRoute"),
    "TabulatedRoute": (".models.tendon_routes", "TabulatedRoute"),
    "plot_solution": (".plot", "plot_solution"),
    "RealtimeResult": (".realtime", "RealtimeResult"),
    "realtime_solver": (".realtime", "realtime_solver"),
}


def __getattr__(name):
    if name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    elif name in _ATTRIBUTES:
        module, attribute = _ATTRIBUTES[name]
        value = importlib.import_module(module, __name__)
        if attribute is not None:
            value = getattr(value, attribute)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | _SUBMODULES | set(_ATTRIBUTES))


__all__ = [
    "AbstractConcentricTubeRobot",
    "AbstractIntegrator",
    "AbstractJacobianMethod",
    "AbstractRobotModel",
    "AbstractRoute",
    "AbstractShootingSolver",
    "ActuationSpec",
    "ActuatorGroup",
    "Adaptive",
    "BVPFiniteDifference",
    "BatchSolution",
    "Event",
    "ConcentricTendonRobot",
    "ConcentricTubeRobot",
    "ConstantPrecurvature",
    "FixedStep",
    "ForwardAutodiff",
    "HelicalRoute",
    "IVPFiniteDifference",
    "Jacobians",
    "Load",
    "LoadedConcentricTubeRobot",
    "ModelDefault",
    "MultipleShooting",
    "Newton",
    "PolynomialAngleRoute",
    "PolynomialPrecurvature",
    "Propagation",
    "PropagatedNewton",
    "RK4",
    "RealtimeResult",
    "Result",
    "RobotFileError",
    "Rod",
    "Segment",
    "Solution",
    "StateLayout",
    "StraightRoute",
    "TabulatedPrecurvature",
    "TabulatedRoute",
    "TendonRobot",
    "Tube",
    "analytic",
    "calibration",
    "check_inputs",
    "control",
    "concentric_tube_robot",
    "dynamics",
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
    "sensing",
    "solve",
    "solve_batch",
    "stability",
    "work_conjugate_compliance",
    "workspace",
]
