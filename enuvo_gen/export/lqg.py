"""export-c of the hardware-aware mode ``lqg``: its C (numbers from Python) and its example's simulated hardware.

Beyond the paper (docs/export.md, docs/design.md). The law's matrices are printed by
``c_names.c_literal_text`` into ``templates/export/lqg.{c,h}.jinja`` (const arrays, no math in the
template); the example ``main_lqg.c.jinja`` simulates the declared hardware with the same noise as
``sim/hardware_loop.py`` (the 10-minute gate that runs it: ``export/gate.py``).

A voltage-mode driver (``[hardware] driver = "voltage"``, docs/export.md "Voltage-mode driver") adds the
generated ``enuvo_motor.c/h`` (derive/motor.py printed by the C printer, from ``generated/``) to the
package: the law clamps into the supply's window and leaves the duty in its state, and the example drives
its plant by the terminal voltage (:func:`motor_sources`, :func:`driver_addition`).
"""
import math
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

from ..c_names import c_literal_text, c_name, precision_named, with_regenerate_command
from ..conventions import packaged_conventions
from ..design.floor_gate import HUNT_INTEGRATIONS, HUNT_WINDOW_S, TRAVEL_BOUND_M, WINDOW_S, FloorRow, HuntRow
from ..hardware import Hardware
from ..design.lqg import GATE_DURATION_S, GATE_THETA0_DEG, LqgDesign
from ..design.verdict import (DURATION_S, SETTLE_PHI_D, SETTLE_PHI_DRIFT, SETTLE_THETA_DEG, SETTLE_WINDOW_FRACTION,
                              SETTLE_WINDOW_S)
from ..io.quoting import shown_name
from ..io.resources import packaged_model_dir
from ..sim.loader import EmittedModel
from ..sim.noise import CHANNELS, DEFAULT_SEED
from .config import C_NAMES, ExportConfig
from .context import (BuildAddition, CoulombLaw, DelayLine, ExportFile, FloorTable, FloorTableRow, GyroChannel,
                      HardwareText,
                      HuntTableRow, IntegralText, LqgLaw, LqgPart, MeasurementIndex, SimulatedHardware, VoltageLaw,
                      c_list, c_rows)

__all__ = ["LQG_FILES", "MOTOR_FILES", "lqg_names", "lqg_context", "voltage_context", "hardware_context",
           "plant_with_parameters", "delay_line", "motor_sources", "driver_addition", "driver_text", "refusal_hint",
           "lqg_part", "lqg_measured_names", "integral_context", "coulomb_context", "floor_table", "PYTHON_FLOOR_HOW",
           "c_floor_how"]


#: The two files of the lqg controller (beside the generated enuvo_controller.h for the status codes).
LQG_FILES = (c_name("file", "lqg", "c"), c_name("file", "lqg", "h"))


#: The generated motor conversions a voltage-mode export adds (generated/c*/enuvo_motor.c/h).
MOTOR_FILES = (c_name("file", "motor", "c"), c_name("file", "motor", "h"))


def motor_sources(hw: Hardware, precision: str, regenerate: str,
                  rendered: "dict[str, bytes] | None" = None) -> dict[str, bytes]:
    """{file: bytes} of the generated motor conversions for a voltage-mode ``hw`` ({} for a current-mode one),
    their banner saying how the export is regenerated: from ``rendered`` (the generation of the export's parameter
    file, ``{"c/enuvo_motor.c": ...}``) or, None, from the shipped generated/ (the paper's file)."""
    if not hw.voltage:
        return {}
    folder = precision_named(precision).folder
    if rendered is None:
        rendered = {f"{folder}/{name}": (packaged_model_dir() / folder / name).read_bytes() for name in MOTOR_FILES}
    return {name: with_regenerate_command(rendered[f"{folder}/{name}"], regenerate) for name in MOTOR_FILES}


def driver_addition(hw: Hardware) -> BuildAddition | None:
    """What a voltage-mode driver adds to the export (the generated motor conversions: files, library, header);
    None for a current-mode driver (its export is unchanged)."""
    if not hw.voltage:
        return None
    return BuildAddition(files=(
        ExportFile(MOTOR_FILES[0], "the voltage-mode driver's conversions V = R_m u + k_e i phi', duty = V/V_s "
                                   "(generated from derive/motor.py)"),
        ExportFile(MOTOR_FILES[1], "their API (drive = i, R_m, k_e, V_s)")),
        library_sources=(MOTOR_FILES[0],), headers=(MOTOR_FILES[1],))


def driver_text(hw: Hardware) -> str:
    """The README's sentence on the driver after the hardware's list: "" for a current-mode driver."""
    if not hw.voltage:
        return ""
    return (f" The driver sets a voltage (beyond the paper; enuvo-gen's `docs/design.md`, \"Voltage-mode driver\"): a "
            f"PWM H-bridge on a {hw.supply_voltage:g} V supply, motor resistance {hw.resistance:g} ohm and back-EMF "
            f"constant {hw.k_e:g} V s/rad; the law clamps its current into what the supply drives at its speed "
            f"estimate and leaves the duty in `state.duty` ([-1, 1]; `{MOTOR_FILES[0]}` holds the conversions, "
            f"generated from derive/motor.py). Write the duty after an OK status; after any other, disable the bridge "
            f"(coast: its enable or sleep pin low, `integration/board.h`'s coast stub), not duty 0, which on most "
            f"H-bridges shorts the motor and brakes while the wheel turns.")


def refusal_hint(hw: Hardware, params_path: "str | Path | None") -> str:
    """What to change in [hardware], and in which file, when the gate fails: the driver's numbers name the supply
    in voltage mode."""
    where = (f"[hardware] in {shown_name(str(params_path))}" if params_path is not None else
             "[hardware] in a parameter file of your own (`enuvo-gen params --template`, then --params FILE)")
    if hw.voltage:
        return (f"the supply drives at most {hw.supply_voltage / hw.resistance:.3g} A at standstill "
                f"(supply_voltage {hw.supply_voltage:g} V / resistance {hw.resistance:g} ohm) and less when the wheel "
                f"turns; change {where} (a higher supply_voltage, a motor of lower resistance, a faster rate, "
                f"less noise) or pass --allow-unstable")
    return f"change {where} (a faster rate, a larger current_limit, less noise) or pass --allow-unstable"


def lqg_names() -> dict[str, str]:
    """The C names of the lqg controller (one place; the templates print them)."""
    return {"source": LQG_FILES[0], "header": LQG_FILES[1], "guard": c_name("guard", "lqg"),
            "init": c_name("function", "lqg", "init"), "step": c_name("function", "lqg", "step"),
            "state_t": c_name("type", "lqg", "state"), "n_state_macro": c_name("constant", "lqg", "n", "state"),
            "n_meas_macro": c_name("constant", "lqg", "n", "meas"), "magic_macro": c_name("constant", "lqg", "magic")}


def lqg_context(d: LqgDesign, precision: str) -> LqgLaw:
    """The lqg law's C record: names, sizes and the matrices as C literals."""
    law = d.law
    at = {name: j for j, name in enumerate(law.measurements)}
    a = law.arrays()

    def lit(v: float) -> str:
        return c_literal_text(float(v), precision)

    def lits(values: Any) -> list[str]:
        return [lit(v) for v in values]

    n_meas = len(law.measurements)
    return LqgLaw(**lqg_names(), n_state=len(law.states), n_meas=n_meas,
                  meas_text=", ".join(f"{n} [{'rad/s' if n.endswith('_d') else 'rad'}]" for n in law.measurements),
                  meas_enum=tuple((c_name("index", "lqg", "meas", n), j, "," if j < n_meas - 1 else "")
                                  for j, n in enumerate(law.measurements)),
                  y=MeasurementIndex(at["theta"], at["phi"], at.get("theta_d")),
                  states_text=", ".join(law.states), sensor_set=law.sensor_set, delay=law.delay,
                  Ac=c_rows([lits(row) for row in a["Ac"]]), Bu=c_list(lits(a["Bu"])),
                  By=c_rows([lits(row) for row in a["By"]]), Cc=c_list(lits(a["Cc"])), Dc=c_list(lits(a["Dc"])),
                  E=c_rows([lits(row) for row in a["E"]]), u_max=lit(law.u_max),
                  # the finite tests on the bit pattern (exact under -ffast-math, as the generated controller's)
                  bits_type=precision_named(precision).bits_type,
                  exponent_mask=precision_named(precision).exponent_mask)


def voltage_context(d: LqgDesign, precision: str) -> VoltageLaw | None:
    """The voltage-mode part of the lqg law's C; None for a current-mode driver."""
    law = d.law
    if not law.voltage:
        return None
    gear, resistance, k_e, supply = law.drive
    return VoltageLaw(motor_header=MOTOR_FILES[1], motor_window=c_name("function", "motor", "window"),
                      motor_voltage=c_name("function", "motor", "voltage"),
                      motor_current=c_name("function", "motor", "current"),
                      set_current=c_name("function", "lqg", "set_current"),
                      Cv=c_list([c_literal_text(v, precision) for v in law.Cv]),
                      Dv=c_list([c_literal_text(v, precision) for v in law.Dv]),
                      drive=c_list([c_literal_text(v, precision) for v in law.drive]),
                      one=c_literal_text(1.0, precision), gear_text=f"{gear:g}", resistance_text=f"{resistance:g}",
                      k_e_text=f"{k_e:g}", supply_text=f"{supply:g}")


def integral_context(d: LqgDesign) -> IntegralText | None:
    """The integral action's part of an ``--integral`` law (design/integral.py); None for the default law. The
    back-calculation gain is read back from the law: xi_z's row of Bu is k_aw (its Ac/By rows carry -k_aw u_cmd)."""
    if "integral" not in d.extra:
        return None
    law = d.law
    index = len(law.states) - 1
    assert law.states[index] == "phi_integral", law.states
    info = d.extra["integral"]
    return IntegralText(index=index, k_z=f"{law.K[-1]:.6g}", k_aw=f"{law.Bu[index]:.6g}",
                        weight=f"{info['integral_weight']:g}", anti_windup_s=f"{info['anti_windup_s']:g}")


def coulomb_context(d: LqgDesign, precision: str) -> CoulombLaw | None:
    """The Coulomb friction compensation of an ``--integral --coulomb`` law (design/friction.py, ``law.coulomb``);
    None without one (the law's C is then byte for byte what it was)."""
    law = d.law
    if not law.coulomb:
        return None
    c_hat, width = law.coulomb
    info = d.extra["coulomb"]
    return CoulombLaw(Cv=c_list([c_literal_text(v, precision) for v in law.Cv]),
                      Dv=c_list([c_literal_text(v, precision) for v in law.Dv]),
                      c_hat=c_literal_text(c_hat, precision), width=c_literal_text(width, precision),
                      tanh="tanh" + precision_named(precision).func_suffix, declared_text=f"{info['declared_a']:g}",
                      c_hat_text=f"{c_hat:g}", width_text=f"{width:g}", factor_text=f"{info['factor']:g}")


#: How the real floor's gate ran without a C compiler (the Python loop), and with one (:func:`c_floor_how`).
PYTHON_FLOOR_HOW = ("enuvo-gen's Python real-floor loop (sim/floor_loop.py; the law's matrices are those of the C, "
                    "double)")


def c_floor_how(precision: str) -> str:
    """How the real floor's gate ran in C (export/floor_harness.py), as the README says it."""
    return (f"the exported {precision} C law against the generated real-floor plant's C (double) with the "
            f"complementary filter and the supply window, host cc")


def floor_table(rows: Sequence[FloorRow], hunts: Sequence[HuntRow], how: str = PYTHON_FLOOR_HOW,
                coulomb_a: float = 0.0) -> FloorTable:
    """The README's real-floor table of an ``--integral`` export (design/floor_gate.py's rows, as printed); with
    ``coulomb_a`` (``--coulomb``) the hunting rows are the gated Coulomb rows, with their verdicts."""
    return FloorTable(
        how=how, travel_bound_cm=f"{100 * TRAVEL_BOUND_M:g}", window_s=f"{WINDOW_S:g}",
        duration_min=f"{GATE_DURATION_S / 60:g}", theta0_deg=f"{GATE_THETA0_DEG:g}", hunt_window_s=f"{HUNT_WINDOW_S:g}",
        hunt_integrations=" / ".join(f"{'RK4' if m == 'rk4' else 'Dormand-Prince 5'} at {n}"
                                     for m, n in HUNT_INTEGRATIONS),
        rows=tuple(FloorTableRow(r.name, r.verdict, "yes" if r.converged else "no", f"{100 * r.travel_m:+.3f}",
                                 f"{100 * r.max_travel_m:.3f}", f"{100 * r.halved_travel_m:+.3f}",
                                 f"{100 * r.dp5_travel_m:+.3f}",
                                 f"{r.theta_spread_deg:.3g}", f"{r.max_phi_d:.3g}", f"{r.current_a:+.3f}")
                   for r in rows),
        hunting=tuple(_hunt_row(h, bool(coulomb_a)) for h in hunts), coulomb_text=f"{coulomb_a:g}" if coulomb_a else None)


def _hunt_row(h: HuntRow, gated: bool) -> HuntTableRow:
    """One Coulomb row as printed; ``gated`` (``--coulomb``): with its verdict and largest |travel| per run."""
    row = HuntTableRow(f"{h.coulomb_a:g}", " / ".join(f"{100 * v:.2f}" for v in h.travel_pp_m),
                       " / ".join(f"{v:.2f}" for v in h.period_s))
    if not gated:
        return row
    return replace(row, verdict=h.verdict if h.converged else f"{h.verdict} (the integrations disagree)",
                   max_travel_cm=" / ".join(f"{100 * v:.3f}" for v in h.max_travel_m))


def plant_with_parameters() -> str:
    """The C name of the generated plant that takes the parameter vector p (codegen's ``<name>_p`` of a function
    with baked-in parameters): what the examples' RK4 integrates under the declared hardware."""
    return c_name("function", "plant_ode") + "_p"


def hardware_context(model: EmittedModel, p: Sequence[float], hw: Hardware, precision: str,
                     duration: float) -> SimulatedHardware:
    """The declared hardware as the lqg example (main_lqg.c.jinja) and the gate's harness simulate it: the plant,
    the noise, the encoder, the delay line and the verdict's bands."""
    names = list(model.config["plant_parameter_names"])
    gyro_bias, gyro_sigma = repr(math.radians(hw.gyro_bias) if hw.gyro else 0.0), repr(math.radians(hw.gyro_noise))
    return SimulatedHardware(
        counts=str(hw.encoder_counts), gyro=GyroChannel(gyro_bias, gyro_sigma) if hw.gyro else None,
        theta0_deg="5.0", duration=repr(duration), seed=str(DEFAULT_SEED), n_p=len(names),
        p=c_list([repr(float(v)) for v in p]), index_m=names.index("m"), index_l=names.index("l"),
        index_jp=names.index("J_p"), channels=str(CHANNELS), two_m53=repr(2.0 ** -53), two_pi=repr(2.0 * math.pi),
        quantum=repr(hw.phi_quantum), tilt_bias=repr(math.radians(hw.tilt_bias)), gyro_bias=gyro_bias,
        tilt_sigma=repr(math.radians(hw.tilt_noise)), gyro_sigma=gyro_sigma, delay_slots=str(max(1, hw.delay)),
        window_s=repr(SETTLE_WINDOW_S), window_fraction=repr(SETTLE_WINDOW_FRACTION),
        settle_theta_deg=repr(SETTLE_THETA_DEG), settle_phi_d=repr(SETTLE_PHI_D), settle_drift=repr(SETTLE_PHI_DRIFT),
        settle_theta=repr(math.radians(SETTLE_THETA_DEG)),
        plant_call="example_plant" if hw.voltage else plant_with_parameters(),
        command="command" if hw.voltage else "u")


def delay_line(delay: int) -> DelayLine | None:
    """The examples' delay line of a computation delay of ``delay`` samples; None without one."""
    return DelayLine(delay) if delay > 0 else None


#: Unit and meaning of the lqg's LQ gain on each plant state, by state name (issue 16: every gain's meaning and
#: unit in the exported README); the order is derive's (the plant state x of design.observer).
_LQG_STATE_GAINS = {"theta": ("A/rad", "tilt estimate (theta > 0 leans towards +x)"),
                    "theta_d": ("A s/rad", "tilt-rate estimate"),
                    "phi": ("A/rad", "wheel angle relative to the body (minus the supervisor's reference)"),
                    "phi_d": ("A s/rad", "wheel-rate estimate")}


def _lqg_gain_rows(K: Sequence[float], delay: int, integral: bool) -> list[tuple[str, str, str, str]]:
    """(symbol, value, unit, meaning) of each lqg gain: u = +K (x_hat, u_{k-1}, ..., u_{k-d}[, z]) [A], x_hat in
    derive's plant state order, z the integral of the encoder's angle with ``integral`` (design/integral.py)."""
    states = packaged_conventions().plant_state_names
    n = len(states)
    rows = [(f"K_{name}", f"{k:.6g}", *_LQG_STATE_GAINS[name]) for name, k in zip(states, K)]
    rows += [(f"K_u{j}", f"{k:.6g}", "A/A", f"the current commanded {j} sample(s) ago (the delay line)")
             for j, k in enumerate(K[n:n + delay], start=1)]
    if integral:
        rows.append(("K_z", f"{K[n + delay]:.6g}", "A/(rad s)", "integral of the encoder's angle (integral action, "
                                                                "beyond the paper)"))
    assert len(rows) == len(K), (len(rows), len(K))
    return rows


def lqg_part(d: LqgDesign, hw: Hardware, model: EmittedModel, p: Sequence[float],
             config: ExportConfig) -> LqgPart:
    """The lqg part of design ``d`` for the declared ``hw``: the law's C records (the law, its
    voltage-mode driver and delay line when present, the simulated hardware of its example), the README's design
    figures, and its files (the law's C, its header, design.toml)."""
    gyro = (f", gyro noise {hw.gyro_noise} deg/s (bias up to {hw.gyro_bias} deg/s, estimated)" if hw.gyro else "")
    hardware = HardwareText(sensor_set=hw.sensor_set, encoder_counts=str(hw.encoder_counts),
                            tilt_noise=str(hw.tilt_noise), tilt_bias=str(hw.tilt_bias), gyro=gyro,
                            bias_estimate=" and the gyro's bias" if hw.gyro else "", delay=str(hw.delay),
                            current_limit=str(hw.current_limit), driver=driver_text(hw))
    adds = BuildAddition(
        files=(ExportFile(LQG_FILES[0], "the hardware-aware controller lqg (the file a firmware needs)"),
               ExportFile(LQG_FILES[1], "its API (includes the controller header for the status codes)"),
               ExportFile("design.toml", "the parameter file of this export: the plant, the [hardware] it was "
                                         "designed and proved for, the design's provenance")),
        library_sources=(LQG_FILES[0],), headers=(LQG_FILES[1],))
    motor = driver_addition(hw)          # voltage mode: the generated motor conversions
    if motor is not None:
        adds = BuildAddition(files=adds.files + motor.files, library_sources=adds.library_sources + motor.library_sources,
                             headers=adds.headers + motor.headers)
    return LqgPart(law=lqg_context(d, config.precision), voltage=voltage_context(d, config.precision),
                   integral=integral_context(d), coulomb=coulomb_context(d, config.precision),
                   delay_line=delay_line(d.law.delay),
                   simulated=hardware_context(model, p, hw, config.precision, DURATION_S), hardware=hardware, candidates=str(d.candidates),
                   K=", ".join(f"{v:.6g}" for v in d.law.K), gain_rows=tuple(_lqg_gain_rows(d.law.K, d.law.delay, "integral" in d.extra)),
                   rho=f"{d.loop_spectral_radius:.6f}", roa=f"{d.roa_deg:.1f}",
                   bound="not available" if d.bound_deg is None else f"{d.bound_deg:.1f}",
                   ratio="—" if d.ratio is None else f"{100 * d.ratio:.1f} %", adds=adds)


def lqg_measured_names() -> dict[str, str]:
    """The C names of what export-c measures for lqg: the law's file, its object and its step function."""
    return {**C_NAMES, "controller_c": LQG_FILES[0], "controller_o": str(Path(LQG_FILES[0]).with_suffix(".o")),
            "step": lqg_names()["step"]}
