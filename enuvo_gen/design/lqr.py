r"""design: controller gains for the firmware rate from the derived linearisation (discrete LQR + estimator).

Beyond the paper (the paper tunes its gains by hand for continuous time). The rule, documented in
``docs/design.md``:

* **LQ** (mode ``lq_est``, law :math:`u = +K z`, :math:`z = (\theta, \phi, \dot\theta, \dot\phi)`):
  exact zero-order-hold discretisation :math:`A_d = e^{A\Delta t}`, :math:`B_d = \int_0^{\Delta t}
  e^{A\tau}d\tau\,B` of the derived linearisation (``EmittedModel.linearization``) at the rate, then the
  discrete-time Riccati equation (``scipy.linalg.solve_discrete_are``) with Bryson's rule
  :math:`Q = \mathrm{diag}(1/\theta_\max^2, 1/\dot\theta_\max^2, 1/\phi_\max^2, 1/\dot\phi_\max^2)`,
  :math:`R = 1/u_\max^2` (a state limit left unstated, ``None``, gives that state weight 0; the tilt and current limits are required) and
  :math:`K_x = -(R + B_d^TPB_d)^{-1}B_d^TPA_d`.
* **Velocity estimation**: the paper's differentiator (14)-(15), whose error poles (the sgn term
  dropped near :math:`e = 0`) are the roots of :math:`s^2 + ks + \gamma`. Placed at
  :math:`\omega_e` with damping :math:`\zeta`: :math:`k = 2\zeta\omega_e`, :math:`\gamma = \omega_e^2`,
  :math:`\omega_e` = ``ESTIMATOR_MULTIPLE`` times the closed-loop bandwidth (largest
  :math:`|\ln z_i|/\Delta t` of :math:`A_d + B_dK_x`), capped at ``ESTIMATOR_CAP``:math:`/\Delta t`
  so that the forward-Euler poles :math:`1 + s\Delta t` stay well inside the unit disc and far
  below Nyquist (:math:`\pi/\Delta t`).
* **Proof on the linear loop**: the spectral radius of the *full* linearised sampled-data loop
  (:func:`loop_matrix`: plant ZOH + the controller's own forward-Euler states), which must be < 1.

Backstepping is not designed here; ``docs/design.md`` shows why (the wheel term's structure).
"""
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..errors import FieldError, UnstableError
from ..hardware import DEFAULT_CURRENT_LIMIT, DEFAULT_RATE
from ..conventions import packaged_conventions
from ..io.atomic import check_file_destination, replace_file
from ..io.quoting import shell_word
from ..params import (Parameters, check_derived, check_float_build, default_parameter_file,
                      load_parameters)
from ..params_toml import parameter_file_text
from ..sim.controllers import ControllerSpec, paper_controller
from ..sim.linear import loop_matrix, spectral_radius, zoh
from ..sim.loader import EmittedModel, load_model
from .lqg import run_design_lqg

if TYPE_CHECKING:
    import argparse


__all__ = ["DesignLimits", "Design", "ESTIMATOR_MULTIPLE", "ESTIMATOR_ZETA", "ESTIMATOR_CAP",
           "zoh", "dlqr", "place_differentiator", "loop_matrix", "spectral_radius", "design",
           "design_controller", "design_toml", "designed_parameters", "design_json", "design_command", "run_design"]

#: Estimator bandwidth as a multiple of the closed-loop bandwidth (a rate estimate 5x faster than the loop).
ESTIMATOR_MULTIPLE = 5.0
#: Damping of the differentiator's error poles (1: critically damped, no overshoot of the rate estimate).
ESTIMATOR_ZETA = 1.0
#: Largest omega_e * dt: forward-Euler poles at z = 1 - omega_e dt >= 0.5 (Nyquist is omega dt = pi).
ESTIMATOR_CAP = 0.5
_RULE = ("discrete LQR (scipy.linalg.solve_discrete_are) on the exact ZOH discretisation of the derived "
         "linearisation, Q and R by Bryson's rule on the limits; differentiator (14)-(15) with error poles "
         "s^2 + k s + gamma placed at omega_e = min(ESTIMATOR_MULTIPLE * closed-loop bandwidth, "
         "ESTIMATOR_CAP / dt), damping zeta")


@dataclass(frozen=True)
class DesignLimits:
    """Bryson's-rule limits. ``None`` leaves a state unweighted.

    Defaults: 5 deg of tilt; the tilt rate unweighted (it is the estimator's, and Bryson's rule on it
    only moves the fast pole); one wheel turn (2 pi rad); 10 rad/s of wheel rate (0.25 m/s with the
    paper's 2.485 cm wheel); the ``[hardware]`` current limit's default of current (``hardware.DEFAULT_CURRENT_LIMIT``,
    1 A: an assumed limit, the paper states none; set your driver's).
    """

    theta_max_deg: float = 5.0
    theta_d_max: float | None = None
    phi_max: float | None = 2.0 * math.pi
    phi_d_max: float | None = 10.0
    u_max: float = DEFAULT_CURRENT_LIMIT

    def __post_init__(self) -> None:
        for name in ("theta_max_deg", "theta_d_max", "phi_max", "phi_d_max", "u_max"):
            value = getattr(self, name)
            if value is None and name not in ("theta_max_deg", "u_max"):
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise FieldError(f"design.limits.{name}", f"must be a finite positive number, not {value!r}")

    def weights(self) -> tuple[tuple[float, ...], float]:
        """(Q diagonal in the plant state order x of the model, R)."""
        limits: dict[str, float | None] = {"theta": math.radians(self.theta_max_deg), "theta_d": self.theta_d_max,
                                           "phi": self.phi_max, "phi_d": self.phi_d_max}
        by_x = [limits[name] for name in packaged_conventions().plant_state_names]
        return tuple(0.0 if v is None else 1.0 / v**2 for v in by_x), 1.0 / self.u_max**2


def dlqr(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR: K (law u = +K x) and the Riccati solution P."""
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(Ad, Bd, Q, R)
    K = -np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    return K, P


def place_differentiator(omega: float, zeta: float = ESTIMATOR_ZETA) -> tuple[float, float]:
    r"""(k, gamma) with the error poles (roots of :math:`s^2 + ks + \gamma`) at natural frequency omega."""
    return 2.0 * zeta * omega, omega**2


def _pairs(values: np.ndarray) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in sorted(values, key=lambda z: (z.real, z.imag))]


@dataclass(frozen=True)
class Design:
    """The result of :func:`design` (everything the TOML and ``--json`` record)."""

    rate: float
    limits: DesignLimits
    Q: tuple
    R: float
    K: tuple                      # z order (theta, phi, theta', phi'), law u = +K z
    k: float
    gamma: float
    bandwidth: float              # closed-loop bandwidth of the LQ state feedback [rad/s]
    omega_e: float                # estimator bandwidth [rad/s]
    capped: bool
    lq_eigenvalues_z: list
    lq_eigenvalues_s: list
    loop_eigenvalues: list
    loop_spectral_radius: float
    loop_states: list
    params_path: str | None
    params: "Parameters" = field(repr=False)

    @property
    def settling_rate(self) -> float:
        """-ln(rho) / dt [1/s]: the slowest decay rate of the full linear loop."""
        return -math.log(self.loop_spectral_radius) * self.rate


def design_controller(model: "EmittedModel", params: "Parameters", gains: "list[float] | tuple[float, ...] | None" = None,
                      nominal: "tuple[float, ...] | None" = None, name: str = "lq_est_design") -> "ControllerSpec":
    """A :class:`~enuvo_gen.sim.controllers.ControllerSpec` of lq_est with the given gain vector."""
    base = paper_controller(model, "lq_est", params)
    return replace(base, name=name, gains=tuple(gains if gains is not None else base.gains),
                   nominal=tuple(nominal if nominal is not None else base.nominal),
                   label="LQ (designed: discrete LQR + placed differentiator) [beyond the paper]")


def design(params_path: "str | Path | None" = None, rate: float = DEFAULT_RATE, limits: DesignLimits = DesignLimits(),
           model: "EmittedModel | None" = None, params: "Parameters | None" = None) -> "Design":
    """Design lq_est gains at ``rate`` [Hz] for the plant of ``params_path`` (default: the paper's).

    ``params``: the file already loaded (export-c passes what it read; ``params_path`` then only names it).
    """
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise FieldError("design.rate", f"must be a finite positive number of Hz, not {rate!r}")
    params = load_parameters(params_path) if params is None else params
    model = load_model() if model is None else model
    # The derived-number checks every --params command makes (ParameterError, exit 2), on generated/'s functions.
    functions = model.derived_functions()
    check_derived(params, functions)
    check_float_build(params, functions)
    p = params.plant_vector()
    dt = 1.0 / rate
    A, B = model.linearization(p)
    Ad, Bd = zoh(A, B, dt)
    q, r = limits.weights()
    try:
        Kx, _ = dlqr(Ad, Bd, np.diag(q), np.array([[r]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UnstableError(f"design at {rate:g} Hz: the discrete Riccati equation has no stabilising solution "
                            f"({exc})") from None
    z = np.linalg.eigvals(Ad + Bd @ Kx)
    s_eq = np.log(z.astype(complex)) * rate
    bandwidth = float(np.max(np.abs(s_eq)))
    omega_e = ESTIMATOR_MULTIPLE * bandwidth
    capped = omega_e * dt > ESTIMATOR_CAP
    omega_e = min(omega_e, ESTIMATOR_CAP * rate)
    k, gamma = place_differentiator(omega_e)
    K = tuple(float(v) for v in Kx.ravel()[model.conventions.z_in_x()])
    gains = list(design_controller(model, params).gains)
    gains[model.gain_names.index("k")] = k
    gains[model.gain_names.index("gamma")] = gamma
    for j, value in zip(model.conventions.group_indices("lq"), K):
        gains[j] = value
    spec = design_controller(model, params, gains)
    F, names = loop_matrix(model, spec, rate)
    eig = np.linalg.eigvals(F)
    rho = spectral_radius(F)
    result = Design(rate=float(rate), limits=limits, Q=tuple(q), R=r, K=K, k=k, gamma=gamma,
                    bandwidth=bandwidth, omega_e=omega_e, capped=capped, lq_eigenvalues_z=_pairs(z),
                    lq_eigenvalues_s=_pairs(s_eq), loop_eigenvalues=_pairs(eig), loop_spectral_radius=rho,
                    loop_states=names, params_path=None if params_path is None else str(params_path),
                    params=params)
    if not rho < 1.0:
        raise UnstableError(f"design at {rate:g} Hz: the linearised sampled-data loop has spectral radius "
                            f"{rho:.6f} >= 1 (unstable)", "try a higher --rate, or a smaller --u-max (a slower loop)")
    return result


def design_command(params_path: "str | Path | None" = None, rate: float = DEFAULT_RATE,
                   out: "str | Path" = "design.toml") -> str:
    """The ``enuvo-gen design`` command line that reproduces a design (for messages and READMEs)."""
    parts = ["enuvo-gen design"]
    if params_path is not None:
        parts.append(f"--params {shell_word(str(params_path))}")
    parts += [f"--rate {rate:g}", f"--out {out}"]
    return " ".join(parts)


# ------------------------------------------------------------------------------- output

def design_json(d: "Design") -> dict[str, Any]:
    """The design as a JSON-ready dict (``enuvo-gen design --json``; also the TOML's [design] table)."""
    lim = d.limits
    return {
        "generator": f"enuvo-gen {__version__} design",
        "mode": "lq_est",
        "rate_hz": d.rate,
        "rule": _RULE,
        "limits": {"theta_max_deg": lim.theta_max_deg, "theta_d_max_rad_s": lim.theta_d_max,
                   "phi_max_rad": lim.phi_max, "phi_d_max_rad_s": lim.phi_d_max, "u_max_a": lim.u_max},
        "Q_diagonal_x": list(d.Q),
        "R": d.R,
        "K": list(d.K),
        "k": d.k,
        "gamma": d.gamma,
        "closed_loop_bandwidth_rad_s": d.bandwidth,
        "estimator_bandwidth_rad_s": d.omega_e,
        "estimator_multiple": ESTIMATOR_MULTIPLE,
        "estimator_zeta": ESTIMATOR_ZETA,
        "estimator_capped": d.capped,
        "lq_closed_loop_eigenvalues_z": d.lq_eigenvalues_z,
        "lq_closed_loop_eigenvalues_s": d.lq_eigenvalues_s,
        "loop_states": list(d.loop_states),
        "loop_eigenvalues_z": d.loop_eigenvalues,
        "loop_spectral_radius": d.loop_spectral_radius,
        "loop_decay_rate_per_s": d.settling_rate,
        "source_parameter_file": d.params_path or "enuvo-gen's paper.toml",
        "source_parameter_sha256": d.params.sha256,
    }


def design_toml(d: "Design") -> str:
    """A parameter file (the schema every ``--params`` command reads, :mod:`enuvo_gen.params_toml`) with the
    designed gains and the design's provenance in ``[design]``."""
    src = shell_word(Path(d.params_path).name) if d.params_path else "enuvo-gen's paper.toml"
    header = [f"Written by enuvo-gen {__version__} design at {d.rate:g} Hz (beyond the paper; docs/design.md).",
              f"Reproduce with: {design_command(d.params_path, d.rate)}",
              "Mode lq_est uses [lq] K and k, gamma of [controller.output_feedback]; the backstepping gains",
              f"are those of {src}, not designed (docs/design.md says why)."]
    how = (f"enuvo-gen design: error poles s^2 + k s + gamma at omega_e = {d.omega_e:.6g} rad/s, "
           f"zeta = {ESTIMATOR_ZETA:g}")
    designed: dict[str, tuple[Any, str]] = {
        f"controller.{gain_set}.{key}": (value, how)
        for gain_set in d.params.table.gain_sets for key, value in (("k", d.k), ("gamma", d.gamma))}
    z = ", ".join(packaged_conventions().lq_state_names)
    designed["lq.K"] = (list(d.K), f"enuvo-gen design: discrete LQR, u = +K z, z = ({z})")

    def source(key: str) -> str:
        return f"from {src}" + (" (not designed)" if key.startswith("controller.") else "")

    return parameter_file_text(d.params, header, source, values=designed, tables={"design": design_json(d)})


def designed_parameters(d: "Design", text: str) -> "Parameters":
    """What loading ``text`` (``design_toml(d)``) gives, built from the design instead of parsed back: the file's
    plant and hardware, the designed k, gamma in every gain set, the designed K; ``sha256`` is the text's (the
    banners of C generated from it record it). Tested against loading the written file."""
    import hashlib

    gains = {name: {**values, "k": d.k, "gamma": d.gamma} for name, values in d.params.gains.items()}
    provenance = json.loads(json.dumps(design_json(d)), object_hook=lambda t: {k: v for k, v in t.items()
                                                                                 if v is not None})
    return replace(d.params, path="design.toml", sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
                   gains=gains, K=tuple(float(v) for v in d.K), design=provenance)


def _written_by_design(head: bytes) -> bool:
    """True for the first bytes of a file design_toml wrote (only such a file may be replaced)."""
    first = head.split(b"\n", 1)[0]
    return first.startswith(b"# Written by enuvo-gen ") and b" design at " in first


def run_design(args: "argparse.Namespace") -> int:
    """CLI entry point of ``enuvo-gen design``."""
    if getattr(args, "mode", "lq_est") == "lqg":
        try:
            return run_design_lqg(args)
        except UnstableError as exc:     # one line naming where the rate came from: the option, or file and key
            where = (f"--rate {args.rate:g}" if args.rate is not None
                     else f"{args.params or default_parameter_file()}: hardware.rate")
            raise UnstableError(f"{where}: {exc.finding}", exc.remedy) from None

    limits = DesignLimits(theta_max_deg=args.theta_max, u_max=DEFAULT_CURRENT_LIMIT if args.u_max is None else args.u_max)
    if args.out:
        check_file_destination(Path(args.out), "--out", ours=_written_by_design)   # before the work
    d = design(args.params, rate=DEFAULT_RATE if args.rate is None else args.rate, limits=limits)
    text = design_toml(d)
    if args.out:
        replace_file(Path(args.out), text.encode("utf-8"), ours=_written_by_design)
    if args.json:
        print(json.dumps(design_json(d), indent=2, sort_keys=True))
    elif not args.out:
        print(text, end="")
    else:
        print(f"wrote {args.out}: lq_est at {d.rate:g} Hz, K = {', '.join(f'{v:.6g}' for v in d.K)}, "
              f"k = {d.k:.6g}, gamma = {d.gamma:.6g}, loop spectral radius {d.loop_spectral_radius:.6f}")
    return 0
