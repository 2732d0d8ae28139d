"""Numbers of the derived model at a parameter file (the `derive --json` payload)."""
from __future__ import annotations

import functools

import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import sympy as sp

from enuvo_gen.derive.model import Model, build_model

from .io.cache import SymbolicCache, cached
from .errors import ParameterError
from .conventions import ParameterTable
from .params import DerivedFunctions, Parameters, check_derived, load_parameters

__all__ = ["load_checked", "load_derive_side", "checked_model", "derived_functions", "model_numbers", "NUMBER_KEYS"]

_DIGITS = 30   # working precision of model_numbers

#: Documented keys of `enuvo-gen derive --json` (README, "derive --json").
NUMBER_KEYS = ("M0_0", "M1", "M2_0", "A_0", "B_0", "C_theta_0", "g_0", "delta", "A_lin", "B_lin",
               "eigenvalues", "controllable", "lq_closed_loop_eigenvalues", "parameters")


def load_derive_side(params_path: "str | Path | None") -> Parameters:
    """The parameter file read with derive's own parameter table (the model's keys and order, even before
    generated/ is regenerated): how generate, check and the derive commands read it."""
    return load_parameters(params_path, ParameterTable.from_config(Model.parameter_table()))


def checked_model(params: Parameters, cache: SymbolicCache | None = None) -> Model:
    """The derived model, with the derived numbers checked at ``params`` (ParameterError).

    ``cache``: a :class:`enuvo_gen.io.cache.SymbolicCache` to take the derived model (and the printed code of
    its NumPy functions, :func:`derived_functions`) from (default: derive and print).
    """
    model = cached(cache, "model", build_model)
    check_derived(params, derived_functions(model, cache))
    return model


def load_checked(params_path: "str | Path | None",
                 cache: SymbolicCache | None = None) -> tuple[Model, Parameters]:
    """Validated parameters plus the derived model; also checks the derived numbers (ParameterError).

    The file's own checks (:func:`load_derive_side`) run before the derivation is built.
    """
    params = load_derive_side(params_path)
    return checked_model(params, cache), params


@functools.lru_cache(maxsize=4)
def _built(model: Model) -> dict[str, Any]:
    """Where :func:`derived_functions` keeps the printed code and the functions of ``model`` (per model
    object: :class:`~derive.model.Model` hashes by identity)."""
    return {}


def derived_functions(model: Model, cache: SymbolicCache | None = None) -> DerivedFunctions:
    """The model's mass matrix, g, delta and linearisation as NumPy functions (built once per model object).

    The code SymPy prints for them (most of the cost) depends on the derivation only: with a ``cache`` it is
    taken from, or stored into, its ``numpy-functions`` entry (also when this process printed it already, so
    every cache it is given holds it); the functions are compiled from that text.
    """
    built = _built(model)
    if cache is not None or "sources" not in built:
        known = built.get("sources")
        sources = cached(cache, "numpy-functions", lambda: _printed_functions(model) if known is None else known)
        built.setdefault("sources", sources)
    if "functions" not in built:
        sources = built["sources"]
        mass, g, delta, lin = (_compiled(name, sources[name]) for name in ("mass_matrix", "g", "delta", "lin"))
        built["functions"] = DerivedFunctions(
            mass_matrix=lambda th, q: mass(th, list(q)), g=lambda th, q: g(th, list(q)),
            delta=lambda q: delta(list(q)), linearization=lambda q: lin(list(q)))
    return built["functions"]


def _printed_functions(model: Model) -> dict[str, str]:
    """{name: the Python source lambdify prints} of the four functions of :func:`derived_functions`."""
    import inspect

    from sympy.printing.numpy import NumPyPrinter

    theta, p = model.state[0], list(model.parameters)
    # The code modules="numpy" prints, run in a namespace holding only numpy: modules="numpy" itself
    # executes `from numpy import *`, which imports all of NumPy's lazy submodules (0.15 s a process).
    # docstring_limit=0: no docstring quoting each expression (printing it took most of the rest).
    how: dict[str, Any] = {"modules": [{"numpy": np}], "printer": NumPyPrinter, "docstring_limit": 0}
    functions = {"mass_matrix": sp.lambdify([theta, p], model.mass_matrix, **how),
                 "g": sp.lambdify([theta, p], model.g, **how),
                 "delta": sp.lambdify([p], model.delta, **how),
                 "lin": sp.lambdify([p], [model.A_lin, model.B_lin], **how)}
    return {name: inspect.getsource(f) for name, f in functions.items()}


def _compiled(name: str, source: str) -> Any:
    """The function ``source`` (printed by :func:`_printed_functions`) defines, in the namespace lambdify
    gives it (numpy, and the builtins and range it provides)."""
    import builtins

    namespace: dict[str, Any] = {"numpy": np, "builtins": builtins, "range": range}
    defined: dict[str, Any] = {}
    exec(compile(source, f"<enuvo-gen derived {name}>", "exec"), namespace, defined)  # noqa: S102 - our printed code
    (function,) = defined.values()
    return function


def _complex_list(values: Iterable[complex]) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in sorted(values, key=lambda z: (z.real, z.imag))]


def model_numbers(model: Model, params: Parameters, cache: SymbolicCache | None = None) -> dict[str, Any]:
    """The ``derive --json`` payload (keys :data:`NUMBER_KEYS`) at the file's plant parameters.

    ``cache``: where to take dC/dtheta from (entry ``C-slope``: it depends on the derivation only and was
    most of this function's SymPy work; default: differentiate). Raises :class:`ParameterError` when M0(0),
    g(0) or delta is not finite at these parameters.
    """
    theta, theta_d = model.state[0], model.state[1]
    # Each number is evaluated with the parameters as 30-digit Floats and rounded to a double once:
    # deterministic, at least as accurate as evaluating in doubles, and (xreplace, not subs) 30x faster.
    values = {s: sp.Float(v, _DIGITS) for s, v in zip(model.parameters, params.plant_vector())}
    at0 = {theta: sp.Integer(0), theta_d: sp.Integer(0)}

    def num(expr: sp.Expr) -> float:
        return float(sp.sympify(expr).xreplace(at0).xreplace(values))

    A_lin = np.array(model.A_lin.xreplace(values), dtype=float)
    B_lin = np.array(model.B_lin.xreplace(values), dtype=float)
    ctrb = np.hstack([np.linalg.matrix_power(A_lin, k) @ B_lin for k in range(A_lin.shape[0])])
    K = np.array(params.K)
    K_x = K[[model.lq_state.index(s) for s in model.state]]   # the paper's K is in z order
    C_slope = num(cached(cache, "C-slope", lambda: sp.diff(model.C, theta)))
    out = {
        "M0_0": num(model.M0), "M1": num(model.M1), "M2_0": num(model.M2),
        "A_0": num(model.A), "B_0": num(model.B), "C_theta_0": C_slope,
        "g_0": num(model.g), "delta": num(model.delta),
        "A_lin": A_lin.tolist(), "B_lin": B_lin[:, 0].tolist(),
        "eigenvalues": _complex_list(np.linalg.eigvals(A_lin)),
        "controllable": bool(np.linalg.matrix_rank(ctrb, tol=1e-9 * np.abs(ctrb).max()) == A_lin.shape[0]),
        "lq_closed_loop_eigenvalues": _complex_list(np.linalg.eigvals(A_lin + B_lin @ K_x[None, :])),
        "parameters": dict(zip((s.name for s in model.parameters), params.plant_vector())),
    }
    for key in ("M0_0", "g_0", "delta"):
        if not math.isfinite(out[key]):
            raise ParameterError(f"{params.path}: plant: {key} is not finite at these parameters")
    return out
