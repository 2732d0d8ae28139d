"""Shared fixtures: the derived (SymPy) model, the paper's parameters and the verdicts, built once.

Names say which model a fixture is: ``derived_model`` is :class:`derive.model.Model` (SymPy),
``runtime_model`` the :class:`enuvo_gen.sim.loader.EmittedModel` loaded from the shipped generated/ (CasADi).

The suite runs in parallel (pytest-xdist, ``-n auto``; scripts/test.sh). Hooks here keep that cheap for
every test, including new ones, without lists of names:

* tests that share a module- or class-scoped fixture run in one worker (an ``xdist_group`` per module),
  so an expensive module fixture (the kill driver, a built wheel) is built once, not once per worker;
* modules are handed out longest first (their seconds in ``tests/durations.json``), so a long one does not
  start last;
* all workers share one cache folder (``XDG_CACHE_HOME``: the symbolic cache, the design store and the
  compiled simulator), kept between runs in pytest's cache folder (``.pytest_cache/d/enuvo-xdg``): every entry
  is keyed by the content it was computed from, so a second run serves what did not change and computes what
  did (a clean checkout, as CI's, starts empty; ``--fresh-cache`` gives a run an empty one of its own);
* a test over :data:`SLOW_SECONDS` without the ``slow`` mark is named at the end of the run, so
  ``pytest -m "not slow"`` (the pre-commit run, README) stays quick.
"""
import json
import os
import shutil
from pathlib import Path

import pytest

#: A test whose call takes longer than this carries ``@pytest.mark.slow`` (so does one whose own module
#: fixture is that slow to build).
SLOW_SECONDS = 2.0
#: Fixtures that take longer than SLOW_SECONDS to build (exports with their gate and evidence, the kill
#: driver, a wheel in a fresh venv): every test that uses one, directly or through another fixture, is marked
#: slow here. A test that asks for one with ``request.getfixturevalue`` carries the mark itself.
SLOW_FIXTURES = frozenset({"exports", "designed", "killed", "installed", "default_export"})


def pytest_addoption(parser):
    parser.addoption("--store-durations", action="store_true",
                     help="after a whole run that passes, write its seconds per test module into "
                          "tests/durations.json (the order modules are handed out in)")
    parser.addoption("--fresh-cache", action="store_true",
                     help="give this run an empty enuvo-gen cache of its own instead of the one kept in "
                          ".pytest_cache between runs")


def pytest_configure(config):
    config.addinivalue_line("markers", f"slow: takes more than {SLOW_SECONDS:g} s (still runs in CI)")
    config.addinivalue_line("markers", "needs_cc: compiles C with the host compiler; skipped when there is none")
    _write_bytecode()


def _write_bytecode():
    """Python's compiled bytecode is written, in this process and in every command a test starts, also where
    PYTHONDONTWRITEBYTECODE is set (as on this project's machine): in the usual ``__pycache__`` folders (ignored
    by git), for the test modules as pytest rewrites them and for enuvo_gen's and derive/'s modules (the
    installed libraries have theirs from pip). Without it each worker re-compiles every test module (1.2 s of
    its start) and each command every enuvo_gen module. Python checks each file against its source's size and
    time, as always.
    """
    import sys

    sys.dont_write_bytecode = False
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)


def _shares_module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope in ("module", "class", "package") for defs in info.name2fixturedefs.values() for d in defs
               if d.baseid)   # baseid "": a fixture of pytest or a plugin, not of a test module


def pytest_collection_modifyitems(config, items):
    """Skip ``needs_cc`` without a compiler; mark users of SLOW_FIXTURES slow; group module-fixture sharers
    per worker; the longest modules first."""
    if not (shutil.which("gcc") or shutil.which("cc")):
        skip = pytest.mark.skip(reason="no C compiler (gcc or cc) on PATH; scripts/setup.sh installs one")
        for item in items:
            if "needs_cc" in item.keywords:
                item.add_marker(skip)
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
        if _shares_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__ if item.module else item.nodeid))
    expected = _expected_module_seconds(items)
    items.sort(key=lambda item: -expected[_module(item.nodeid)])   # stable: the order within a module is kept


#: Seconds each test module took in a whole run of the suite (``pytest --store-durations`` rewrites it). Modules
#: are handed out longest first, so that no long module starts last and keeps one worker busy while the other
#: idles: in name order the wheel workflow (20 s) started last, and one worker ran 118 s, the other 104 s.
#: Only the order depends on it; a module it does not know counts SLOW_SECONDS for each of its slow tests.
DURATIONS = Path(__file__).with_name("durations.json")


def _module(nodeid: str) -> str:
    return nodeid.split("::")[0]


def _expected_module_seconds(items) -> dict:
    try:
        recorded = json.loads(DURATIONS.read_text())
    except (OSError, ValueError):
        recorded = {}
    guess: dict = {}
    for item in items:
        module = _module(item.nodeid)
        guess[module] = guess.get(module, 0.0) + (SLOW_SECONDS if "slow" in item.keywords else 0.0)
    return {module: float(recorded.get(module, seconds)) for module, seconds in guess.items()}


#: Seconds per module of this run (setup, call and teardown of every test), for ``--store-durations``.
_MODULE_SECONDS: dict = {}


#: (seconds, phase, node id) of each test over SLOW_SECONDS without the slow mark, for the summary.
_SEEN: list = []


def pytest_runtest_logreport(report):
    # The call only: a shared fixture's setup is charged to whichever test happens to need it first.
    if report.when == "call" and report.duration > SLOW_SECONDS and "slow" not in report.keywords:
        _SEEN.append((report.duration, report.when, report.nodeid))
    module = _module(report.nodeid)
    _MODULE_SECONDS[module] = _MODULE_SECONDS.get(module, 0.0) + report.duration


def pytest_sessionfinish(session, exitstatus):
    """``--store-durations``: write this run's seconds per module into :data:`DURATIONS` (the controller does,
    which receives every worker's reports), after a whole run that passed."""
    if not session.config.getoption("store_durations") or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    if exitstatus != 0:
        return
    text = json.dumps({m: round(t, 1) for m, t in sorted(_MODULE_SECONDS.items())}, indent=1) + "\n"
    staging = DURATIONS.with_name(DURATIONS.name + ".tmp")
    staging.write_text(text)
    os.replace(staging, DURATIONS)


def pytest_terminal_summary(terminalreporter):
    if _SEEN:
        terminalreporter.section(f"over {SLOW_SECONDS:g} s without the slow mark (add @pytest.mark.slow)")
        for duration, when, nodeid in sorted(_SEEN, reverse=True):
            terminalreporter.write_line(f"{duration:6.1f} s {when:5s} {nodeid}")


def _kept_cache(config):
    """The cache folder kept between runs (module doc), or None: ``--fresh-cache``, pytest's cache plugin off
    (``-p no:cacheprovider``), or a folder enuvo-gen would refuse to trust (then each run has its own, as the
    commands would otherwise print a warning)."""
    from enuvo_gen.io.trusted import private_dir_problem

    if config.getoption("fresh_cache") or getattr(config, "cache", None) is None:
        return None
    folder = config.cache.mkdir("enuvo-xdg")
    os.chmod(folder, 0o700)
    return folder if private_dir_problem(folder) is None else None


@pytest.fixture(scope="session", autouse=True)
def _private_user_cache(request, tmp_path_factory):
    """CLI runs in tests use the suite's cache folder (module doc), never the user's ~/.cache/enuvo-gen.

    The command line reads XDG_CACHE_HOME for its default --cache-dir (library code takes folders
    explicitly); the design store and the compiled-simulator cache follow it too.
    """
    old = os.environ.get("XDG_CACHE_HOME")
    kept = _kept_cache(request.config)
    if kept is not None:
        # entries are written atomically and a miss is computed once under the entry's lock, so all workers
        # and all runs filling it at once are safe (tests/test_cache.py, tests/test_design_store.py)
        os.environ["XDG_CACHE_HOME"] = str(kept)
    elif os.environ.get("PYTEST_XDIST_WORKER"):
        # one folder for all workers of this run (their basetemps share a parent)
        shared = tmp_path_factory.getbasetemp().parent / "xdg-cache"
        shared.mkdir(exist_ok=True)
        os.environ["XDG_CACHE_HOME"] = str(shared)
    else:
        os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg-cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture(scope="session")
def runtime_model():
    from enuvo_gen.sim.loader import load_model
    return load_model()


def _suite_cache():
    """The suite's symbolic cache (the folder :func:`_private_user_cache` set up), as the commands open it."""
    from enuvo_gen.io.cache import SymbolicCache, user_cache_dir
    return SymbolicCache(user_cache_dir())


@pytest.fixture(scope="session")
def derived_model(paper_params):
    """The derivation, from the suite's cache as every command takes it (``numbers.checked_model``): the first
    worker to need it derives it, the other reads it (a cached model equals a fresh one: test_cache)."""
    from enuvo_gen.numbers import checked_model
    return checked_model(paper_params, _suite_cache())


@pytest.fixture(scope="session")
def paper_params():
    from enuvo_gen.params import load_parameters
    return load_parameters()


@pytest.fixture(scope="session")
def paper_values(derived_model, paper_params):
    """Plant parameter Symbol -> value of the shipped paper.toml."""
    return dict(zip(derived_model.parameters, paper_params.plant_vector()))


@pytest.fixture(scope="session")
def verdicts(derived_model, paper_params):
    """id -> Verdict at the paper's values, through the suite's cache as ``enuvo-gen verify`` computes them
    (``report.verification``; the same list as ``verify_all()`` without a cache, test_cache)."""
    from enuvo_gen.report import verification
    return {v.id: v for v in verification(derived_model, paper_params, _suite_cache())[0]}


@pytest.fixture(scope="session")
def forms(paper_values):
    from enuvo_gen.derive.verify import derived_forms
    return derived_forms(paper_values)


def shared_once(tmp_path_factory, name, build):
    """``build(folder)`` once per test run, even with several xdist workers; returns the folder.

    The first worker to ask builds it under a file lock in the folder all workers' temporary folders
    share; the others wait for the lock and reuse it. ``build`` must fill ``folder`` (which it creates).
    """
    import fcntl

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    folder, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if folder.exists():
                shutil.rmtree(folder)   # a build that failed earlier in this run
            build(folder)
            done.touch()
    return folder


@pytest.fixture(scope="session")
def default_export(tmp_path_factory):
    """The default ``export-c`` (designed lq_est, float, 1 kHz), built once per run: copy it before writing."""
    from enuvo_gen.export.pipeline import export_c

    return shared_once(tmp_path_factory, "default-export", lambda folder: export_c(folder))

