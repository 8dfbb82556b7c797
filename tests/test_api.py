"""The public API's shape: what each public module exports, and that results are
`eqx.Module`s (not named tuples or plain dataclasses)."""

import importlib
import inspect

import equinox as eqx
import pytest

PUBLIC_MODULES = [
    "ctr_jax",
    "ctr_jax.accuracy",
    "ctr_jax.analytic",
    "ctr_jax.calibration",
    "ctr_jax.control",
    "ctr_jax.dynamics",
    "ctr_jax.equilibria",
    "ctr_jax.lie",
    "ctr_jax.plot",
    "ctr_jax.realtime",
    "ctr_jax.robot_files",
    "ctr_jax.sensing",
    "ctr_jax.stability",
    "ctr_jax.workspace",
]

#: What the public functions return.
RESULTS = [
    ("ctr_jax", "Solution"),
    ("ctr_jax", "Jacobians"),
    ("ctr_jax.accuracy", "IntegrationError"),
    ("ctr_jax.accuracy", "StepChoice"),
    ("ctr_jax.accuracy", "StepTable"),
    ("ctr_jax.calibration", "CalibrationResult"),
    ("ctr_jax.calibration", "NelderMeadResult"),
    ("ctr_jax.control", "Trace"),
    ("ctr_jax.dynamics", "Trajectory"),
    ("ctr_jax.equilibria", "Equilibria"),
    ("ctr_jax.equilibria", "PathResult"),
    ("ctr_jax.realtime", "RealtimeResult"),
    ("ctr_jax.stability", "Stability"),
    ("ctr_jax.workspace", "WorkspaceResult"),
    ("ctr_jax.workspace", "SweepResult"),
]


@pytest.mark.parametrize("name", PUBLIC_MODULES)
def test_every_public_module_lists_its_names(name):
    module = importlib.import_module(name)
    exported = getattr(module, "__all__", None)
    assert exported is not None, f"{name} has no __all__"
    assert len(set(exported)) == len(exported), f"{name}.__all__ repeats a name"
    for attr in exported:
        assert not attr.startswith("_"), f"{name}.__all__ exports private {attr}"
        assert hasattr(module, attr), f"{name}.__all__ names {attr}, which is missing"


@pytest.mark.parametrize("module, name", RESULTS)
def test_results_are_modules(module, name):
    cls = getattr(importlib.import_module(module), name)
    assert inspect.isclass(cls) and issubclass(cls, eqx.Module), f"{module}.{name}"
    assert not issubclass(cls, tuple), f"{module}.{name} is still a tuple"


def test_no_public_result_is_a_named_tuple():
    """Named tuples left in the public API are inputs a model declares (segments,
    events), never results."""
    allowed = {"Segment", "Event"}
    for name in PUBLIC_MODULES:
        module = importlib.import_module(name)
        for attr in module.__all__:
            obj = getattr(module, attr)
            if inspect.isclass(obj) and issubclass(obj, tuple):
                assert attr in allowed, f"{name}.{attr} is a named tuple"
