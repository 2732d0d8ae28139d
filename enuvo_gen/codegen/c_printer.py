"""Print the outputs of one FunctionSpec as C99 statements: one CSE, inputs as array accessors.

The printer is a whitelist: it prints the nodes the derived model uses (+, *, powers, sin, cos,
tan, exp, log, atan, sqrt, Abs, sign, numbers) and raises :class:`CPrintError` on anything else,
so an unexpected node never turns into a silently wrong or uncompilable C line. Every Symbol is
printed through a table (input -> ``x[0]`` / ``p[3]`` / a by-value scalar argument, CSE
temporary -> ``t0`` .. ``tn``): user symbol names never reach C, and a symbol missing from the
table is an error.

Two precisions, one code path (:data:`enuvo_gen.c_names.PRECISIONS`, re-exported here): ``double``, and ``float`` where every literal
carries the ``f`` suffix and every libm call is the ``f`` variant (``sinf``, ``fabsf``), so the
output compiles with ``-Wdouble-promotion -Wconversion -Werror``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Mapping

import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import precedence

from ..c_names import DOUBLE, FLOAT, PRECISIONS, Precision, c_literal_text
from ..errors import CPrintError

if TYPE_CHECKING:
    from .specs import FunctionSpec

__all__ = ["CPrintError", "Precision", "PRECISIONS", "DOUBLE", "FLOAT", "SIGN_HELPER",
           "EnuvoCPrinter", "PrintedBody", "input_accessors", "print_body", "c_literal", "BodyMemo"]

#: Name of the static inline sign helper every generated .c that needs it defines.
SIGN_HELPER = "enuvo_sign"
_TEMPORARY = re.compile(r"^t[0-9]+$")




def c_literal(value: float, precision: Precision) -> str:
    """A C floating literal that rounds to ``value`` in ``precision`` (finite values only)."""
    return c_literal_text(value, precision.name)


# Nodes the printer accepts; everything else raises. (Integer/Rational/Float cover the singletons.)
_FUNCTIONS = {sp.sin: "sin", sp.cos: "cos", sp.tan: "tan", sp.exp: "exp", sp.log: "log",
              sp.atan: "atan", sp.tanh: "tanh"}
_ALLOWED = (sp.Symbol, sp.Integer, sp.Rational, sp.Float, sp.Add, sp.Mul, sp.Pow, sp.Abs,
            sp.sign) + tuple(_FUNCTIONS)


class EnuvoCPrinter(C99CodePrinter):
    """C99 printer with a symbol table, a precision and a whitelist of nodes.

    Parameters
    ----------
    symbols : dict
        Symbol (or Dummy) -> C text (``"x[0]"``, ``"t3"``). Every free symbol must be in it.
    precision : Precision
    """

    printmethod = "_enuvo_ccode"

    def __init__(self, symbols: Mapping[sp.Symbol, str], precision: Precision) -> None:
        super().__init__({"strict": True})
        self._symbols = dict(symbols)
        self._precision = precision

    # -- dispatch: whitelist first --------------------------------------------------------------
    def _print(self, expr: Any, **kwargs: Any) -> str:
        if isinstance(expr, sp.Basic) and not isinstance(expr, _ALLOWED):
            raise CPrintError(f"the C printer has no rule for {type(expr).__name__}: {expr}")
        return super()._print(expr, **kwargs)

    def emptyPrinter(self, expr: Any) -> str:  # noqa: N802 (SymPy's name)
        raise CPrintError(f"the C printer cannot print {type(expr).__name__}: {expr!r}")

    # -- leaves ---------------------------------------------------------------------------------
    def _print_Symbol(self, expr: Any) -> str:
        try:
            return self._symbols[expr]
        except KeyError:
            raise CPrintError(f"symbol {expr} is neither an input nor a temporary") from None

    _print_Dummy = _print_Symbol

    def _print_Integer(self, expr: Any) -> str:
        return c_literal(int(expr), self._precision)

    _print_Zero = _print_One = _print_NegativeOne = _print_Integer

    def _print_Rational(self, expr: Any) -> str:
        num = c_literal(int(expr.p), self._precision)
        den = c_literal(int(expr.q), self._precision)
        return f"({num}/{den})"

    _print_Half = _print_Rational

    def _print_Float(self, expr: Any) -> str:
        return c_literal(float(expr), self._precision)

    # -- operators and functions ----------------------------------------------------------------
    def _func(self, name: str) -> str:
        return name + self._precision.func_suffix

    def _print_Pow(self, expr: Any) -> str:
        base, exponent = expr.args
        b = self.parenthesize(base, precedence(expr))
        one = c_literal(1, self._precision)
        if exponent.is_Integer and 2 <= abs(int(exponent)) <= 4:
            product = "*".join([b] * abs(int(exponent)))
            return f"({product})" if exponent > 0 else f"({one}/({product}))"
        if exponent == -1:
            return f"({one}/{b})"
        if exponent == sp.Rational(1, 2):
            return f"{self._func('sqrt')}({self._print(base)})"
        if exponent == sp.Rational(-1, 2):
            return f"({one}/{self._func('sqrt')}({self._print(base)}))"
        return f"{self._func('pow')}({self._print(base)}, {self._print(exponent)})"

    def _print_Abs(self, expr: Any) -> str:
        return f"{self._func('fabs')}({self._print(expr.args[0])})"

    def _print_sign(self, expr: Any) -> str:
        return f"{SIGN_HELPER}({self._print(expr.args[0])})"

    def _print_Function(self, expr: Any) -> str:
        name = _FUNCTIONS.get(expr.func)
        if name is None:
            raise CPrintError(f"the C printer has no rule for the function {expr.func.__name__}")
        return f"{self._func(name)}({', '.join(self._print(a) for a in expr.args)})"

    _print_sin = _print_cos = _print_tan = _print_exp = _print_log = _print_atan = _print_tanh = _print_Function


@dataclass(frozen=True)
class PrintedBody:
    """The C statements of one function: temporaries, then one assignment per output entry.

    Attributes
    ----------
    temporaries : tuple of (str, str)
        ``(name, C expression)`` in evaluation order (``t0`` first).
    assignments : tuple of (str, str)
        ``(lvalue, C expression)``, e.g. ``("xdot[2]", "x[3]")``, outputs in spec order,
        entries column-major.
    uses_sign : bool
        Whether the body calls the sign helper.
    operation_count : int
        ``sympy.count_ops`` of the printed expressions (after CSE when it was applied).
    """

    temporaries: tuple[tuple[str, str], ...]
    assignments: tuple[tuple[str, str], ...]
    uses_sign: bool
    operation_count: int


def input_accessors(spec: FunctionSpec, scalar_by_value: bool = True) -> dict[Any, str]:
    """Symbol -> C text for the spec's inputs: ``port[j]``, or ``port`` for a by-value scalar."""
    table: dict[Any, str] = {}
    for port in spec.inputs:
        if _TEMPORARY.match(port.name) or port.name == SIGN_HELPER:
            raise CPrintError(f"{spec.name}: input name {port.name!r} collides with a C temporary")
        for j, sym in enumerate(port.flat()):
            by_value = scalar_by_value and port.size == 1
            table[sym] = port.name if by_value else f"{port.name}[{j}]"
    for port in spec.outputs:
        if _TEMPORARY.match(port.name) or port.name == SIGN_HELPER:
            raise CPrintError(f"{spec.name}: output name {port.name!r} collides with a C temporary")
    return table


@lru_cache(maxsize=64)
def _cse(exprs: tuple[Any, ...]) -> Any:
    """One CSE over all expressions (cached: both precisions print the same CSE)."""
    # Dummies: no user symbol can collide with a temporary, whatever its name.
    return sp.cse(list(exprs), symbols=sp.numbered_symbols("t", cls=sp.Dummy), order="canonical")


#: A memo of printed bodies, passed explicitly: (spec name, precision, cse, scalar_by_value) -> body.
BodyMemo = dict[tuple[str, str, bool, bool], PrintedBody]


def print_body(spec: FunctionSpec, precision: Precision, cse: bool = True,
               scalar_by_value: bool = True, memo: BodyMemo | None = None) -> PrintedBody:
    """Print every output of ``spec`` after one CSE over all of them (deterministic order).

    ``sympy.cse`` with ``order="canonical"`` sorts by SymPy's default sort key, which does not
    depend on hashing, so the body is identical under any ``PYTHONHASHSEED`` (tested).

    ``memo``: bodies to serve by (spec name, precision, cse, scalar_by_value), and where to record
    a body printed anew. Only for one fixed set of specs whose names identify them: ``render_all``
    passes the bodies of a :class:`enuvo_gen.io.cache.SymbolicCache` entry for the specs of the derived
    model (the entry's key covers derive/, specs.py and this module).
    """
    key = (spec.name, precision.name, cse, scalar_by_value)
    if memo is not None and key in memo:
        return memo[key]
    body = _print_body(spec, precision, cse, scalar_by_value)
    if memo is not None:
        memo[key] = body
    return body


def _print_body(spec: FunctionSpec, precision: Precision, cse: bool, scalar_by_value: bool) -> PrintedBody:
    table = input_accessors(spec, scalar_by_value)
    exprs = [sp.sympify(e) for port in spec.outputs for e in port.flat()]
    lvalues = [f"{port.name}[{j}]" for port in spec.outputs for j in range(port.size)]
    replacements, reduced = _cse(tuple(exprs)) if cse else ([], exprs)
    for k, (tmp, _) in enumerate(replacements):
        table[tmp] = f"t{k}"
    printer = EnuvoCPrinter(table, precision)
    temporaries = tuple((f"t{k}", printer.doprint(value)) for k, (_, value) in enumerate(replacements))
    assignments = tuple((lv, printer.doprint(e)) for lv, e in zip(lvalues, reduced))
    every = [v for _, v in replacements] + list(reduced)
    uses_sign = any(e.has(sp.sign) for e in every)
    ops = sum(sp.count_ops(e) for e in every)
    return PrintedBody(temporaries, assignments, uses_sign, int(ops))
