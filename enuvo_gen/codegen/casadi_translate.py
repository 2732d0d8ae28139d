"""Translate SymPy expressions to CasADi SX by walking the expression tree (no string round trip)."""
from __future__ import annotations

from typing import Any, Mapping

import casadi as ca
import sympy as sp

from ..errors import UntranslatableError

__all__ = ["UntranslatableError", "to_casadi"]


_FUNCTIONS = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.sqrt: ca.sqrt, sp.Abs: ca.fabs, sp.sign: ca.sign, sp.atan: ca.atan, sp.tanh: ca.tanh,
}


def to_casadi(expr: Any, symbols: Mapping[Any, Any]) -> Any:
    """Return the CasADi SX for ``expr``; ``symbols`` maps every free SymPy Symbol to an SX.

    Raises :class:`UntranslatableError` naming the node or the symbol that cannot be translated.
    """
    cache: dict[Any, Any] = {}

    def walk(e: Any) -> Any:
        if e in cache:
            return cache[e]
        if isinstance(e, sp.Symbol):
            if e not in symbols:
                raise UntranslatableError(f"symbol {e} has no CasADi input")
            out = symbols[e]
        elif e.is_Integer or e.is_Rational or e.is_Float:
            out = ca.SX(float(e))
        elif e is sp.pi:
            out = ca.SX(float(sp.pi))
        elif isinstance(e, sp.Add):
            args = [walk(x) for x in e.args]
            out = args[0]
            for x in args[1:]:
                out = out + x
        elif isinstance(e, sp.Mul):
            args = [walk(x) for x in e.args]
            out = args[0]
            for x in args[1:]:
                out = out * x
        elif isinstance(e, sp.Pow):
            base, exponent = e.args
            b = walk(base)
            if exponent == -1:
                out = 1 / b
            elif exponent.is_Integer and exponent > 0:
                out = b ** int(exponent)
            elif exponent == sp.Rational(1, 2):
                out = ca.sqrt(b)
            else:
                out = b ** walk(exponent)
        elif isinstance(e, (sp.Min, sp.Max)):
            fn = ca.fmin if isinstance(e, sp.Min) else ca.fmax
            args = [walk(x) for x in e.args]
            out = args[0]
            for x in args[1:]:
                out = fn(out, x)
        elif e.func in _FUNCTIONS:
            out = _FUNCTIONS[e.func](*[walk(x) for x in e.args])
        else:
            raise UntranslatableError(f"no CasADi translation for {e.func.__name__}: {e}")
        cache[e] = out
        return out

    return walk(sp.sympify(expr))
