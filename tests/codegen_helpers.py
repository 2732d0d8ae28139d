"""Shared helpers of the test_codegen_* files: compile rendered C, call it with ctypes, references.

The compiled libraries are cached per (rendered sources, precision), so every test file shares one
compilation per session whatever order the files run in.
"""
import atexit
import ctypes
import hashlib
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
import sympy as sp

from enuvo_gen.c_names import c_name, precision_named
from enuvo_gen.conventions import packaged_conventions
from enuvo_gen.errors import CompileError

__all__ = ["GCC_FLAGS", "FLOAT_FLAGS", "compile_c", "library", "CTypesFunction", "lambdified",
           "casadi_eval", "np_type", "ControllerState", "ControllerConfig", "rel_err", "bind_controller"]

#: Sizes of the controller's state and gain arrays (controller_config.json), the C structs' array lengths.
_N_STATE = packaged_conventions().sizes["controller_state"]
_N_GAIN = packaged_conventions().sizes["gains"]

GCC_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-fPIC", "-shared"]
FLOAT_FLAGS = ["-Wdouble-promotion", "-Wconversion"]

_TMP = Path(tempfile.mkdtemp(prefix="enuvo-codegen-tests-"))
atexit.register(shutil.rmtree, _TMP, True)


def compile_c(sources, precision, name="lib"):
    """Write ``sources`` ({file name: bytes}) to a fresh folder and build a shared library.

    Raises CompileError with gcc's stderr on any warning (``-Werror``).
    """
    if shutil.which("gcc") is None:
        raise CompileError("gcc not found")
    digest = hashlib.sha256(b"".join(k.encode() + v for k, v in sorted(sources.items()))).hexdigest()[:16]
    folder = _TMP / f"{name}-{precision}-{digest}"
    out = folder / f"{name}.so"
    if out.exists():   # built by this process from these very sources and flags (_TMP is this process's own)
        return out
    folder.mkdir(parents=True, exist_ok=True)
    for fname, blob in sources.items():
        (folder / fname).write_bytes(blob)
    c_files = sorted(f for f in sources if f.endswith(".c"))
    flags = GCC_FLAGS + (FLOAT_FLAGS if precision == "float" else [])
    proc = subprocess.run(["gcc", *flags, "-o", str(out), *c_files, "-lm"], cwd=folder,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise CompileError(f"gcc failed on {c_files}", proc.stderr)
    return out


_LIBS = {}


def library(files, precision):
    """ctypes CDLL of the model and controller sources of ``precision`` in a render_all() dict."""
    folder = precision_named(precision).folder
    sources = {Path(k).name: v for k, v in files.items() if k.startswith(folder + "/")}
    path = compile_c(sources, precision)
    if path not in _LIBS:
        _LIBS[path] = ctypes.CDLL(str(path))
    return _LIBS[path]


def np_type(precision):
    return np.dtype(precision_named(precision).numpy_dtype).type


def c_type(precision):
    return ctypes.c_double if precision == "double" else ctypes.c_float


class CTypesFunction:
    """Call a generated C function of ``spec`` with flat NumPy inputs; returns flat outputs.

    Scalars are passed by value, vectors and outputs as arrays (the generated convention).
    """

    def __init__(self, lib, c_name, spec, precision, skip_inputs=()):
        self.spec = spec
        self.dtype = np_type(precision)
        self.ct = c_type(precision)
        self.inputs = [p for p in spec.inputs if p.name not in skip_inputs]
        self.fn = getattr(lib, c_name)
        self.fn.restype = None
        argtypes = []
        for port in self.inputs:
            argtypes.append(self.ct if port.size == 1 else ctypes.POINTER(self.ct))
        argtypes += [ctypes.POINTER(self.ct)] * len(spec.outputs)
        self.fn.argtypes = argtypes

    def __call__(self, *values):
        args, keep = [], []
        for port, v in zip(self.inputs, values):
            arr = np.ascontiguousarray(np.atleast_1d(v), dtype=self.dtype)
            assert arr.size == port.size, (port.name, arr.size)
            keep.append(arr)
            args.append(self.ct(arr[0]) if port.size == 1 else arr.ctypes.data_as(ctypes.POINTER(self.ct)))
        outs = [np.full(port.size, np.nan, dtype=self.dtype) for port in self.spec.outputs]
        args += [o.ctypes.data_as(ctypes.POINTER(self.ct)) for o in outs]
        self.fn(*args)
        return [o.astype(np.float64) for o in outs]


@lru_cache(maxsize=64)
def lambdified(spec):
    """SymPy reference: f(*flat inputs) -> list of flat outputs (NumPy, float64)."""
    syms = [s for port in spec.inputs for s in port.flat()]
    exprs = [e for port in spec.outputs for e in port.flat()]
    f = sp.lambdify(syms, exprs, modules=[{"sign": np.sign}, "numpy"], cse=False)
    sizes = [port.size for port in spec.outputs]

    def call(*values):
        flat = np.concatenate([np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in values])
        out = np.array([float(v) for v in f(*flat)])
        return np.split(out, np.cumsum(sizes)[:-1])
    return call


@lru_cache(maxsize=64)
def _casadi_function(spec):
    from enuvo_gen.codegen.casadi_functions import casadi_function
    return casadi_function(spec)


def casadi_eval(spec, *values):
    f = _casadi_function(spec)
    res = f(*[np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in values])
    res = res if isinstance(res, (list, tuple)) else [res]
    return [np.asarray(r, dtype=np.float64).flatten(order="F") for r in res]


def rel_err(a, b):
    """Entrywise error relative to the port's magnitude: max |a-b| / max(|b|_inf, tiny)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = max(np.max(np.abs(b)), 1e-300)
    return float(np.max(np.abs(a - b)) / scale)


@lru_cache(maxsize=None)
def _structs(precision, n_state, n_gain):
    real = c_type(precision)

    class State(ctypes.Structure):
        _fields_ = [("magic", ctypes.c_uint32), ("s", real * n_state), ("u_last", real)]

    class Config(ctypes.Structure):
        _fields_ = [("mode", ctypes.c_int), ("gains", real * n_gain), ("saturate", ctypes.c_int),
                    ("u_max", real)]
    return State, Config


def ControllerState(precision, n_state=_N_STATE, n_gain=_N_GAIN):  # noqa: N802 (a struct factory)
    return _structs(precision, n_state, n_gain)[0]


def ControllerConfig(precision, n_state=_N_STATE, n_gain=_N_GAIN):  # noqa: N802
    return _structs(precision, n_state, n_gain)[1]


def bind_controller(lib, precision):
    """(dll, State, Config, real) of a compiled controller library (a path or a loaded CDLL): default_config,
    init and step bound with their C signatures (enuvo_controller.h), names from ``enuvo_gen.c_names``."""
    real = c_type(precision)
    State, Config = _structs(precision, _N_STATE, _N_GAIN)
    dll = lib if isinstance(lib, ctypes.CDLL) else ctypes.CDLL(str(lib))
    default_config = getattr(dll, c_name("function", "controller", "default_config"))
    default_config.restype, default_config.argtypes = Config, [ctypes.c_int]
    init = getattr(dll, c_name("function", "controller", "init"))
    init.restype = ctypes.c_int
    init.argtypes = [ctypes.POINTER(State), ctypes.POINTER(Config), real, real]
    step = getattr(dll, c_name("function", "controller", "step"))
    step.restype = ctypes.c_int
    step.argtypes = [ctypes.POINTER(State), ctypes.POINTER(Config)] + [real] * 5 + [ctypes.POINTER(real)]
    return dll, State, Config, real
