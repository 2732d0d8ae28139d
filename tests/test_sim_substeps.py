"""The RK4 substeps of the compiled simulator's step functions are calls of one RK4-step function
(sim/plant.py ``substepped_function``): the same numbers, bit for bit, as the substeps inlined, and C that does
not grow with their count."""
import numpy as np
import pytest

from enuvo_gen.io.compile import compiled
from enuvo_gen.sim.controllers import PAPER_CONTROLLERS, step_function
from enuvo_gen.sim.hardware_loop import HardwareLoop


def _random_inputs(f, n, seed, fill=None):
    """n seeded random points of ``f``'s inputs, one column block per point (``fill``: name -> generator)."""
    rng = np.random.default_rng(seed)
    args = []
    for j in range(f.n_in()):
        rows, cols = f.size_in(j)
        make = (fill or {}).get(f.name_in(j))
        args.append(make(rng, n) if make else 0.3 * rng.normal(size=(rows, cols * n)))
    return args


def _loop_inputs(model, mode):
    nominal = np.array(model.plant_parameters)
    return {"w": lambda rng, n: 0.5 * rng.normal(size=(14, n)),
            "gains": lambda rng, n: np.tile(np.array(model.gains(mode))[:, None], n),
            "p_nom": lambda rng, n: np.tile(nominal[:, None], n),
            "p_plant": lambda rng, n: nominal[:, None] * (1 + 0.1 * rng.normal(size=(11, n))),
            "dt": lambda rng, n: 10 ** rng.uniform(-5, -2, size=(1, n)),
            "u_max": lambda rng, n: np.where(rng.random((1, n)) < 0.5, np.inf, rng.uniform(0.1, 5, (1, n)))}


def _outputs(f, args, n):
    return [np.asarray(o) for o in f.map(n)(*args)]


def _assert_bit_identical(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.mark.parametrize("mode", PAPER_CONTROLLERS)
def test_looped_substeps_equal_the_inlined_substeps_bit_for_bit(runtime_model, mode):
    """``expand()`` inlines every call (the form the step had before: 10 substeps, 10 copies of the plant)."""
    for substeps in (2, 7):
        f = step_function(runtime_model, mode, substeps)
        assert f.is_a("MXFunction")
        inlined = f.expand()
        assert inlined.n_instructions() > 0.8 * substeps * runtime_model["plant_ode"].n_instructions()
        args = _random_inputs(f, 400, substeps, _loop_inputs(runtime_model, mode))
        _assert_bit_identical(_outputs(f, args, 400), _outputs(inlined, args, 400))


def test_one_substep_is_one_sx_function(runtime_model):
    assert step_function(runtime_model, "bs_est", 1).is_a("SXFunction")


def _drive(rng, n):
    return np.vstack([rng.uniform(5, 20, (1, n)), rng.uniform(0.5, 5, (1, n)), rng.uniform(0.001, 0.05, (1, n)),
                      rng.uniform(3, 24, (1, n))])


def _prm(rng, n):          # (b_theta, b_gyro, q, u_max, dt)
    return np.vstack([0.01 * rng.normal(size=(2, n)), 10 ** rng.uniform(-4, -2, (1, n)), rng.uniform(0.5, 5, (1, n)),
                      10 ** rng.uniform(-4, -2, (1, n))])


@pytest.mark.parametrize("voltage", [False, True], ids=["current", "voltage"])
def test_hardware_loop_substeps_equal_the_inlined_substeps(runtime_model, voltage):
    loop = HardwareLoop(runtime_model, backend="vm")
    nominal = np.array(runtime_model.plant_parameters)
    fill = {"prm": _prm, "drive": _drive,
            "p": lambda rng, n: nominal[:, None] * (1 + 0.1 * rng.normal(size=(11, n)))}
    for delay in (0, 2):
        f = loop._step(5, 3, delay, 3, voltage)
        args = _random_inputs(f, 300, delay, fill)
        _assert_bit_identical(_outputs(f, args, 300), _outputs(f.expand(), args, 300))


@pytest.mark.needs_cc
def test_compiled_looped_substeps_equal_the_inlined_substeps(runtime_model, tmp_path):
    """The compiled C of both forms (cc -O2: no reassociation, so the same operations give the same bits)."""
    f = step_function(runtime_model, "bs_est", 2)
    args = _random_inputs(f, 300, 3, _loop_inputs(runtime_model, "bs_est"))
    _assert_bit_identical(_outputs(compiled(f, tmp_path), args, 300),
                          _outputs(compiled(f.expand(), tmp_path), args, 300))


def test_generated_c_does_not_grow_with_the_substeps(runtime_model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)               # (Function.generate writes into the working folder)
    sizes = []
    for substeps in (2, 20):
        f = step_function(runtime_model, "bs_est", substeps)
        f.generate(f"{f.name()}.c", {"with_header": False})
        sizes.append((tmp_path / f"{f.name()}.c").stat().st_size)
    assert sizes[1] < 1.25 * sizes[0]         # (a few lines a call; inlined, 20 substeps are 8x the C of 2)


@pytest.mark.needs_cc
def test_one_batch_driver_library_serves_every_substep_count(runtime_model, tmp_path):
    """The batch driver loops over the substeps in C: runs at 1, 3 and 7 substeps build one library for the mode,
    and give the summaries of the VM's full runs exactly."""
    from enuvo_gen.sim.batch import BatchRunner
    from enuvo_gen.sim.controllers import controller
    from enuvo_gen.sim.rates import initial_state
    from enuvo_gen.sim.simulate import SimOptions, Simulator

    spec = controller(runtime_model, "bs_sf_nowheel")
    starts = [initial_state(d) for d in (1.0, 20.0, 95.0)]
    batched = BatchRunner(Simulator(runtime_model, SimOptions(cache_dir=str(tmp_path))), jobs=1)
    full = BatchRunner(Simulator(runtime_model, SimOptions(backend="vm")), jobs=1)
    for substeps in (1, 3, 7):
        ours, reference = (r.summaries(spec, starts, 0.3, max_substep=1e-3 / substeps) for r in (batched, full))
        assert [s.extra["substep_s"] for s in ours] == [1e-3 / substeps] * 3
        assert [s.numbers() for s in ours] == [s.numbers() for s in reference]
    assert [p.name.split("_")[:3] for p in tmp_path.glob("*.so")] == [["law", "bs", "sf"]]
