"""Build CasADi SX Functions from function specs and save them as .casadi files."""
import casadi as ca

from .casadi_translate import to_casadi

__all__ = ["casadi_function", "casadi_file_name"]


def casadi_file_name(spec):
    return f"{spec.name}.casadi"


def casadi_function(spec):
    """An SX Function with the spec's named inputs and outputs (matrices keep their shape)."""
    sx_inputs = [ca.SX.sym(port.name, *port.shape) for port in spec.inputs]
    table = {}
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
