"""Build CasADi SX Functions from function specs and save them as .casadi files."""
from __future__ import annotations

import casadi as ca

from .casadi_translate import to_casadi
from .specs import FunctionSpec

__all__ = ["casadi_function", "casadi_file_name", "casadi_file_bytes"]


def casadi_file_name(spec: FunctionSpec) -> str:
    """``<name>.casadi``: the file a spec is saved to under ``casadi/``."""
    return f"{spec.name}.casadi"


def casadi_function(spec: FunctionSpec) -> ca.Function:
    """An SX Function with the spec's named inputs and outputs (matrices keep their shape)."""
    sx_inputs = [ca.SX.sym(port.name, *port.shape) for port in spec.inputs]
    table: dict[object, object] = {}
    for port, sx in zip(spec.inputs, sx_inputs):
        for j, sym in enumerate(port.flat()):
            table[sym] = sx[j]
    outputs = []
    for port in spec.outputs:
        rows, cols = port.shape
        flat = [to_casadi(e, table) for e in port.flat()]
        outputs.append(ca.reshape(ca.vertcat(*flat), rows, cols))
    return ca.Function(spec.name, sx_inputs, outputs,
                       [p.name for p in spec.inputs], [p.name for p in spec.outputs])


def casadi_file_bytes(function: ca.Function) -> bytes:
    """The bytes ``function.save(path)`` writes, made in memory (CasADi's ``StringSerializer`` packs the same
    stream its ``FileSerializer`` writes), so that enuvo-gen's own writer writes and checks them."""
    serializer = ca.StringSerializer()
    serializer.pack(function)
    return serializer.encode().encode("ascii")
