"""generate/check: the committed generated/ is what render_all writes, staleness, atomicity, determinism."""
import ctypes
import difflib
import json
import os
import re
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from codegen_helpers import CTypesFunction, compile_c, lambdified
from enuvo_gen.derive.model import build_model
from enuvo_gen.io.cache import SymbolicCache, user_cache_dir
from enuvo_gen.cli import main
from enuvo_gen.io.atomic import debris
from enuvo_gen.codegen.generate import GenerateConfig, check, generate_all, render_all, stale_report
from enuvo_gen.codegen.jinja_env import TEMPLATES_DIR
from enuvo_gen.codegen.specs import build_specs
from enuvo_gen.errors import ParameterError, TemplateError
from enuvo_gen.params import default_parameter_file, load_parameters

REPO_ROOT = Path(__file__).resolve().parent.parent
#: The committed generated/ of this checkout (the golden files).
DEFAULT_OUT = REPO_ROOT / "generated"


def _config(**kwargs):
    """A GenerateConfig that takes the symbolic work from the suite's cache (tests/conftest.py), as the command
    line does by default: its entries are keyed by the derive sources, so what it serves is what this code derives
    (tests/test_cache.py renders cold and warm and compares both with generated/)."""
    return GenerateConfig(cache=SymbolicCache(user_cache_dir()), **kwargs)


@lru_cache(maxsize=1)
def _rendered():
    return render_all(_config())


def _tree(folder):
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- golden: the only exact-text test -------------------------------------------------------

@pytest.mark.slow
def test_committed_generated_equals_render_all():
    files = _rendered()
    problems = []
    for name in sorted(files):
        path = DEFAULT_OUT / name
        if not path.is_file():
            problems.append(f"missing: generated/{name}")
            continue
        committed = path.read_bytes()
        if committed != files[name]:
            if name.endswith(".casadi"):
                problems.append(f"differs: generated/{name} (binary)")
            else:
                diff = difflib.unified_diff(committed.decode().splitlines(), files[name].decode().splitlines(),
                                            f"generated/{name}", "render_all()", lineterm="", n=1)
                problems.append("\n".join(list(diff)[:60]))
    assert not problems, "\n".join(problems) + "\n\ngenerated/ is stale: run enuvo-gen generate"


def test_generated_holds_nothing_render_all_does_not_write():
    extra = sorted(set(_tree(DEFAULT_OUT)) - set(_rendered()))
    assert not extra, f"files in generated/ that render_all does not write: {extra}; run enuvo-gen generate"


def test_manifest_records_every_file_tool_version_parameter_file_and_templates():
    files = _rendered()
    manifest = json.loads(files["manifest.json"])
    assert set(manifest["files"]) == set(files) - {"manifest.json"}
    assert manifest["version"] and manifest["parameter_file_sha256"] == load_parameters().sha256
    assert set(manifest["templates"]) == {p.name for p in TEMPLATES_DIR.glob("*.jinja")}
    assert manifest["file_templates"]["c_float/enuvo_controller.c"] == ["controller.c.jinja", "macros.c.jinja"]
    assert manifest["file_templates"]["c_float/enuvo_controller.h"] == ["controller.h.jinja"]


def test_banner_names_inputs_and_has_no_time_or_absolute_path():
    files = _rendered()
    manifest = json.loads(files["manifest.json"])
    for name in (n for n in files if n.endswith((".c", ".h"))):
        head = files[name].decode().split("*/", 1)[0]
        assert "DO NOT EDIT" in head and "enuvo-gen generate" in head
        assert manifest["parameter_file_sha256"] in head
        for template in manifest["file_templates"][name]:
            assert f"template {template}  {manifest['templates'][template]}" in head
        assert str(REPO_ROOT) not in files[name].decode()
        assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", head)


# --- check ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def generated_once(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "generated"
    generate_all(out, _config())
    return out


@pytest.fixture
def out(generated_once, tmp_path):
    """A fresh copy of one generation (generating again for every test would be slow)."""
    target = tmp_path / "generated"
    for name, blob in _tree(generated_once).items():
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        (target / name).write_bytes(blob)
    return target


def test_check_passes_on_a_fresh_generation(out):
    assert check(out, _config()) == []


@pytest.mark.slow
def test_check_names_a_one_character_hand_edit(out, capsys):
    path = out / "c" / "enuvo_model.c"
    text = path.read_bytes()
    i = text.index(b"xdot[1] = ") + len(b"xdot[1] = ")
    path.write_bytes(text[:i] + b"-" + text[i + 1:] if text[i:i + 1] != b"-" else text[:i] + b"+" + text[i + 1:])
    assert stale_report(out, _config()) == [("c/enuvo_model.c", "hand edit (differs from the hash its manifest records)")]
    assert main(["check", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "stale: c/enuvo_model.c (hand edit" in err and "enuvo-gen generate" in err


def _stale_with_edited_template(out, tmp_path, template, old, new):
    """stale_report of ``out`` against an override folder holding ``template`` with ``old`` -> ``new``."""
    override = tmp_path / "templates"
    override.mkdir()
    text = (TEMPLATES_DIR / template).read_text()
    assert old in text
    (override / template).write_text(text.replace(old, new))
    return dict(stale_report(out, _config(templates_dir=str(override))))


def test_check_names_files_of_a_changed_template(out, tmp_path):
    report = _stale_with_edited_template(out, tmp_path, "controller.h.jinja", "No anti-windup", "No anti windup")
    assert set(report) == {"c/enuvo_controller.h", "c_float/enuvo_controller.h", "manifest.json"}
    assert report["c/enuvo_controller.h"] == "template controller.h.jinja changed"


def test_check_names_every_file_of_a_changed_macro_template(out, tmp_path):
    """macros.c.jinja is imported by every .c template (model, controller, motor and the real-floor plant's):
    every set of files goes stale."""
    report = _stale_with_edited_template(out, tmp_path, "macros.c.jinja", "SymPy's sign", "SymPy sign")
    c_files = {f"{folder}/enuvo_{stem}.c" for folder in ("c", "c_float")
               for stem in ("model", "controller", "motor", "floor")}
    assert set(report) == c_files | {"manifest.json"}
    assert report["c/enuvo_model.c"] == "template macros.c.jinja changed"


@pytest.mark.slow
def test_check_names_files_of_a_changed_parameter_file(out, tmp_path):
    params = tmp_path / "heavier.toml"
    params.write_text(default_parameter_file().read_text().replace("value = 0.5392", "value = 0.6"))
    report = dict(stale_report(out, _config(params_path=str(params))))
    for name in ("c/enuvo_model.c", "c_float/enuvo_controller.c", "controller_config.json"):
        assert report[name] == "parameter file changed"
    assert "casadi/plant_ode.casadi" not in report   # parameters are an input there
    assert main(["check", "--out", str(out), "--params", str(params)]) == 1


def test_check_names_missing_and_extra_files(out):
    (out / "c" / "enuvo_model.h").unlink()
    (out / "c" / "notes.txt").write_text("x")
    assert stale_report(out, _config()) == [("c/enuvo_model.h", "missing"), ("c/notes.txt", "not generated (extra file)")]


# --- atomicity ------------------------------------------------------------------------------

def test_bad_parameter_file_leaves_out_dir_unchanged(out, tmp_path):
    before = _tree(out)
    bad = tmp_path / "bad.toml"
    bad.write_text(default_parameter_file().read_text().replace("value = 0.5392", "value = -1.0"))
    with pytest.raises(ParameterError, match=r"plant\.m: must be positive"):
        generate_all(out, _config(params_path=str(bad)))
    assert _tree(out) == before


@pytest.mark.parametrize("broken, match", [
    ("{{ no_such_name }}", r"model\.c\.jinja: 'no_such_name' is undefined"),
    ("{% for x in functions %}", r"model\.c\.jinja: line 1: .*"),
    ("{% include 'missing.jinja' %}", r"missing\.jinja not found"),
])
def test_broken_template_leaves_out_dir_unchanged(out, tmp_path, broken, match):
    before = _tree(out)
    override = tmp_path / "templates"
    override.mkdir()
    (override / "model.c.jinja").write_text(broken)
    with pytest.raises(TemplateError, match=match):
        generate_all(out, _config(templates_dir=str(override)))
    assert _tree(out) == before
    assert debris(out) == []  # no staging left


def test_template_override_replaces_only_that_template(tmp_path):
    override = tmp_path / "templates"
    override.mkdir()
    (override / "model.h.jinja").write_text("/* custom header */\n")
    files = render_all(_config(templates_dir=str(override)))
    assert files["c/enuvo_model.h"].decode().endswith("\n/* custom header */\n")
    assert files["c/enuvo_model.c"] == _rendered()["c/enuvo_model.c"]


# --- determinism ----------------------------------------------------------------------------

@pytest.mark.slow
def test_generation_is_identical_under_different_hash_seeds(tmp_path):
    trees = []
    for seed in ("0", "4242"):
        target = tmp_path / f"seed{seed}"
        env = dict(os.environ, PYTHONHASHSEED=seed)
        subprocess.run([sys.executable, "-m", "enuvo_gen", "generate", "--out", str(target)],
                       check=True, env=env, cwd=tmp_path, capture_output=True)
        trees.append(_tree(target))
    assert trees[0] == trees[1]
    assert trees[0] == {k: v for k, v in _rendered().items()}


# --- a parameter change ---------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.needs_cc
def test_parameter_change_changes_constants_and_baked_functions_follow_derivation(tmp_path):
    """A heavier body and a longer pendulum: new constants, and the baked C equals the derivation
    evaluated at the new parameters."""
    new = tmp_path / "heavy_long.toml"
    new.write_text(default_parameter_file().read_text()
                   .replace("value = 0.5392", "value = 0.8").replace("value = 0.1073", "value = 0.15"))
    params = load_parameters(new)
    files = render_all(_config(params_path=str(new)))
    old_c, new_c = _rendered()["c/enuvo_model.c"].decode(), files["c/enuvo_model.c"].decode()
    assert "    0.5392, /* m [kg] */" in old_c and "    0.8, /* m [kg] */" in new_c
    assert "    0.15, /* l [m] */" in new_c and "0.1073" not in new_c
    g0 = [json.loads(f["controller_config.json"])["initial_state"]["ghat"]["value"] for f in (files, _rendered())]
    assert g0[0] != g0[1]
    lib = ctypes.CDLL(str(compile_c({k[2:]: v for k, v in files.items() if k.startswith("c/")}, "double",
                                    name="heavy")))
    specs = {s.name: s for s in build_specs(build_model())}
    p_new = np.array(params.plant_vector())
    p_old = np.array(load_parameters().plant_vector())
    rng = np.random.default_rng(5)
    moved = 0.0
    for name in ("plant_ode", "reduced", "wheel_gain"):
        spec = specs[name]
        baked = CTypesFunction(lib, f"enuvo_{name}", spec, "double", skip_inputs=("p",))
        ref = lambdified(spec)
        for _ in range(50):
            values = {"x": np.array([rng.uniform(-1.4, 1.4), rng.uniform(-8, 8), 0.0, rng.uniform(-30, 30)]),
                      "u": rng.uniform(-3, 3, 1), "theta": rng.uniform(-1.4, 1.4, 1),
                      "theta_d": rng.uniform(-8, 8, 1)}
            args = [values[p.name] for p in spec.inputs if p.name != "p"]
            full_new = [p_new if p.name == "p" else values[p.name] for p in spec.inputs]
            full_old = [p_old if p.name == "p" else values[p.name] for p in spec.inputs]
            for c, r_new, r_old in zip(baked(*args), ref(*full_new), ref(*full_old)):
                np.testing.assert_allclose(c, r_new, rtol=1e-12, atol=1e-12 * np.max(np.abs(r_new)))
                moved = max(moved, float(np.max(np.abs(r_new - r_old)) / np.max(np.abs(r_new))))
    assert moved > 1e-2   # the new parameters really change the functions

def test_casadi_version_of_the_casadi_entry_is_read_without_importing_casadi_or_metadata():
    """The CasADi files' cache entry is named for CasADi's version, read from its dist-info folder's name: the
    installed version, without importing CasADi or importlib.metadata (0.04 s of email parsing a warm run)."""
    from importlib.metadata import version

    code = ("import sys; from enuvo_gen.codegen.generate import _casadi_version; v = _casadi_version(); "
            "print(v, 'importlib.metadata' in sys.modules, 'casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == [version("casadi"), "False", "False"]
