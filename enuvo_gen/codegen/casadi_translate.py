"""Translate SymPy expressions to CasADi SX by walking the expression tree (no string round trip)."""
from __future__ import annotations

import operator
from typing import Any, Callable, Mapping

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
    return _Translator(symbols).walk(sp.sympify(expr))


def _fold(args: list[Any], combine: Callable[[Any, Any], Any]) -> Any:
    """``args`` combined from the left: ``combine(combine(a0, a1), a2)...``."""
    out = args[0]
    for x in args[1:]:
        out = combine(out, x)
    return out


class _Translator:
    """One translation: the symbols' SX inputs and a cache of the nodes translated so far (a subexpression shared
    in the tree is translated once)."""

    def __init__(self, symbols: Mapping[Any, Any]) -> None:
        self.symbols = symbols
        self.cache: dict[Any, Any] = {}

    def walk(self, e: Any) -> Any:
        """The SX of the node ``e``, from the cache when it was translated before."""
        if e in self.cache:
            return self.cache[e]
        out = self.node(e)
        self.cache[e] = out
        return out

    def node(self, e: Any) -> Any:
        """The SX of ``e`` by its kind: a symbol, a number, pi, a sum, a product, a power, a min or max, a
        function of :data:`_FUNCTIONS`; UntranslatableError for any other."""
        if isinstance(e, sp.Symbol):
            return self.symbol(e)
        if e.is_Integer or e.is_Rational or e.is_Float:
            return ca.SX(float(e))
        if e is sp.pi:
            return ca.SX(float(sp.pi))
        if isinstance(e, sp.Add):
            return _fold(self.args(e), operator.add)
        if isinstance(e, sp.Mul):
            return _fold(self.args(e), operator.mul)
        if isinstance(e, sp.Pow):
            return self.power(e)
        if isinstance(e, (sp.Min, sp.Max)):
            return _fold(self.args(e), ca.fmin if isinstance(e, sp.Min) else ca.fmax)
        if e.func in _FUNCTIONS:
            return _FUNCTIONS[e.func](*self.args(e))
        raise UntranslatableError(f"no CasADi translation for {e.func.__name__}: {e}")

    def symbol(self, e: Any) -> Any:
        """The SX input of the symbol ``e``; UntranslatableError when it has none."""
        if e not in self.symbols:
            raise UntranslatableError(f"symbol {e} has no CasADi input")
        return self.symbols[e]

    def args(self, e: Any) -> list[Any]:
        """The SX of each argument of ``e``, in order."""
        return [self.walk(x) for x in e.args]

    def power(self, e: Any) -> Any:
        """``base ** exponent``: a reciprocal, an integer power, a square root, or a general power."""
        base, exponent = e.args
        b = self.walk(base)
        if exponent == -1:
            return 1 / b
        if exponent.is_Integer and exponent > 0:
            return b ** int(exponent)
        if exponent == sp.Rational(1, 2):
            return ca.sqrt(b)
        return b ** self.walk(exponent)
