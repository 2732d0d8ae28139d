"""The export's typed context (export/context.py): for every mode it is frozen plain data (records, tuples and
leaves, no mapping) that round-trips (typed -> JSON -> typed renders the same files export-c wrote); every export
template sees ``ctx`` only, names only fields the records have, and takes no decision of its own (every ``if``
tests whether an optional part is present)."""
import dataclasses
import json
import re
import typing
from pathlib import Path

import jinja2
import jinja2.nodes as nodes
import pytest

from enuvo_gen.export import context as export_context
from enuvo_gen.export import pipeline as export
from enuvo_gen.codegen.jinja_env import TEMPLATES_DIR, environment, render_template
from enuvo_gen.errors import TemplateError
from enuvo_gen.export.context import (BuildAddition, BuildPart, CSources, ExportContext, ExportFile, build_with,
                                      c_list, c_rows, render_export, template_namespace)
from enuvo_gen.export.config import EXPORT_MARKER
from enuvo_gen.export.gate import GateRow

pytestmark = [pytest.mark.needs_cc, pytest.mark.slow]

#: One export per mode (the paper modes' file gains fall or drift: written with --allow-unstable, so their README
#: carries the warnings), as export_c keyword arguments; each is an export other tests of the run make too (so the
#: design store serves its design, gate rows and evidence), the designed lq_est in double as test_export_gate.py's.
EXPORTS = {"lqg": {},
           "lq_est": {"mode": "lq_est", "allow_unstable": True, "precision": "double"},
           "bs_sf": {"mode": "bs_sf", "gains": "file", "allow_unstable": True},
           "bs_est": {"mode": "bs_est", "gains": "file", "allow_unstable": True, "precision": "double"}}
#: The templates of the pipeline that print through ``ctx`` only (the folder's file each renders to).
CTX_TEMPLATES = {"export/README.md.jinja": "README.md", "export/Makefile.jinja": "Makefile",
                 "export/CMakeLists.txt.jinja": "CMakeLists.txt"}
#: Every export template (export-c's, the lqg law's, the supervisor's, the verdict's, the integration example's and
#: the gate's harness), by name.
ALL_TEMPLATES = sorted(str(path.relative_to(TEMPLATES_DIR)) for path in (TEMPLATES_DIR / "export").rglob("*.jinja"))
#: Every record a context can hold, by name (the JSON's type tags).
RECORDS = {cls.__name__: cls for cls in vars(export_context).values()
           if isinstance(cls, type) and dataclasses.is_dataclass(cls)}
LEAVES = (str, int, float, bool, type(None))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """mode -> (export folder, the ExportContext export-c rendered its README with)."""
    seen = {}

    def recording(template, ctx):
        seen[template] = ctx
        return render_export(template, ctx)

    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(export, "render_export", recording)
        for mode, options in EXPORTS.items():
            seen.clear()
            folder = export.export_c(tmp_path_factory.mktemp(mode) / "pkg", **options)
            out[mode] = (folder, seen["export/README.md.jinja"])
    return out


def plain(value):
    """The context as JSON data: records tagged with their class, tuples tagged."""
    if dataclasses.is_dataclass(value):
        return {"record": type(value).__name__,
                "fields": {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}}
    if isinstance(value, tuple):
        return {"tuple": [plain(v) for v in value]}
    assert isinstance(value, LEAVES), f"{type(value).__name__} is not plain data: {value!r}"
    return value


def typed(data):
    """The inverse of :func:`plain`."""
    if isinstance(data, dict) and "record" in data:
        return RECORDS[data["record"]](**{name: typed(v) for name, v in data["fields"].items()})
    if isinstance(data, dict):
        return tuple(typed(v) for v in data["tuple"])
    return data


def walk(value, path="ctx"):
    """(path, value) of every record, tuple and leaf below ``value``."""
    yield path, value
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            yield from walk(getattr(value, f.name), f"{path}.{f.name}")
    elif isinstance(value, tuple):
        for j, v in enumerate(value):
            yield from walk(v, f"{path}[{j}]")


@pytest.mark.parametrize("mode", EXPORTS)
def test_the_context_is_frozen_plain_data(exported, mode):
    _, ctx = exported[mode]
    assert isinstance(ctx, ExportContext) and ctx.controller.mode == mode
    kinds = set()
    for path, value in walk(ctx):
        if dataclasses.is_dataclass(value):
            assert type(value).__dataclass_params__.frozen, path
            computed = [n for n, v in vars(type(value)).items() if not n.startswith("__")
                        and (callable(v) or isinstance(v, property))]
            assert not computed, f"{path}: a template could call {computed}"     # data only, no methods
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(value, dataclasses.fields(value)[0].name, None)
        elif not isinstance(value, tuple):      # no mapping: every name table is a record with named fields
            assert isinstance(value, LEAVES), f"{path}: {type(value).__name__} is not a record, a tuple or a leaf"
        kinds.add(type(value).__name__)
    assert {"CNames", "VerdictPart"} <= kinds
    if mode == "lqg":
        assert {"LqgLaw", "SimulatedHardware", "SupervisorNames", "ReferenceText", "IntegrationPart"} <= kinds


@pytest.mark.parametrize("mode", EXPORTS)
def test_a_template_sees_ctx_and_nothing_else(exported, mode):
    _, ctx = exported[mode]
    namespace = template_namespace(ctx)
    assert list(namespace) == ["ctx"] and namespace["ctx"] is ctx


@pytest.mark.parametrize("mode", EXPORTS)
def test_the_context_round_trips_and_renders_the_files_export_c_wrote(exported, mode):
    folder, ctx = exported[mode]
    text = json.dumps(plain(ctx), sort_keys=True)
    again = typed(json.loads(text))
    assert again == ctx and json.dumps(plain(again), sort_keys=True) == text
    for template, name in CTX_TEMPLATES.items():
        assert render_export(template, again) == (folder / name).read_text(encoding="utf-8"), name


@pytest.mark.parametrize("mode", EXPORTS)
def test_each_mode_has_its_parts_and_lists_every_file_it_wrote(exported, mode):
    folder, ctx = exported[mode]
    lqg = mode == "lqg"
    # every mode's example prints the one-line verdict (issue 16): the verdict part is in each
    assert (ctx.lqg is not None, ctx.supervisor is not None, ctx.verdict is not None) == (lqg, lqg, True)
    assert (ctx.gains is None) == lqg
    outcomes = [ctx.gate.lqg_proof, ctx.gate.nominal_hardware, ctx.gate.failure]
    assert sum(o is not None for o in outcomes) == 1, outcomes
    written = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    assert [f.name for f in ctx.build.files] == written
    assert all(f.description for f in ctx.build.files)
    assert len(ctx.build.library.sources) == len(ctx.build.library.objects) == (3 if lqg else 1)
    if lqg:             # the drive's figures or the sentence that it fell: exactly one
        assert (ctx.supervisor.drive is None) != (ctx.supervisor.fall is None)
        assert (ctx.lqg.delay_line is None) == (ctx.lqg.law.delay == 0)


@pytest.mark.parametrize("mode", EXPORTS)
def test_every_file_names_the_command_that_made_this_export(exported, mode):
    """Issue 18, item 12: each banner's "Regenerate with" is this export's own export-c command (the lqg export's
    generated C named --gains file, which export-c refuses for lqg)."""
    folder, ctx = exported[mode]
    marker = json.loads((folder / EXPORT_MARKER).read_text())
    named = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix != ".png":
            for command in re.findall(r"regenerate with:\s*(enuvo-gen [^\n]*)", path.read_text(), re.IGNORECASE):
                named.setdefault(command.strip(), []).append(path.name)
    assert list(named) == [marker["regenerate"]] == [ctx.controller.regenerate], named
    assert len(named[marker["regenerate"]]) >= 8


@pytest.mark.parametrize("mode", EXPORTS)
def test_every_c_name_the_readme_gives_exists_in_the_folder(exported, mode):
    """The README names only what the folder holds (the lqg README named ENUVO_MODE_LQG and the paper controller's
    API, neither of which is the lqg law's)."""
    folder, ctx = exported[mode]
    readme = (folder / "README.md").read_text()
    text = "".join(p.read_text() for p in folder.rglob("*") if p.is_file() and p.name != "README.md"
                   and p.suffix != ".png")
    names = [p.name for p in folder.rglob("*")]
    named = set(re.findall(r"\b(?:enuvo|ENUVO)_\w+", readme))
    assert named and not sorted(n for n in named if n not in text and not any(f.startswith(n) for f in names))
    if mode == "lqg":
        assert f"## API (see `{ctx.lqg.law.header}`)" in readme and f"stack of `{ctx.lqg.law.step}`" in readme


@pytest.mark.parametrize("mode", EXPORTS)
def test_every_statement_of_balanced_names_all_three_bands(exported, mode):
    """Issue 18, item 14: the exported files say what "balanced" means as design.verdict.settled judges it: the
    tilt, the wheel speed and the drift of phi (the paper modes' README named the first two only, while the
    example's exit 0 and the gate require all three)."""
    from enuvo_gen.design.verdict import SETTLE_PHI_DRIFT

    folder, _ = exported[mode]
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix != ".png":
            text = path.read_text()
            for m in re.finditer(r"\|phi'\| <= ", text):
                sentence = text[m.end():m.end() + 160]
                assert "drift" in sentence and f"{SETTLE_PHI_DRIFT!r} rad/s" in sentence, (path.name, sentence)


def _chain(node):
    """``ctx.a.b`` as ("a", "b"), or None when ``node`` is not an attribute chain rooted at ``ctx``."""
    names = []
    while isinstance(node, nodes.Getattr):
        names.append(node.attr)
        node = node.node
    return tuple(reversed(names)) if isinstance(node, nodes.Name) and node.name == "ctx" and names else None


def _hint(chain):
    """The type hint of the field ``ctx.<chain>`` (from ExportContext); AssertionError naming the first attribute
    of ``chain`` that its record does not have."""
    cls, hint = ExportContext, None
    for j, name in enumerate(chain):
        assert cls is not None, f"ctx.{'.'.join(chain[:j])} is not a record: it has no field {name!r}"
        hints = typing.get_type_hints(cls, vars(export_context), {"GateRow": GateRow})
        assert name in hints, f"ctx.{'.'.join(chain[:j + 1])}: {cls.__name__} has no field {name!r}"
        hint = hints[name]
        records = [a for a in (typing.get_args(hint) or (hint,)) if dataclasses.is_dataclass(a)]
        cls = records[0] if records else None
    return hint


def _optional(chain):
    """True when the last field of ``chain`` (from ExportContext) is typed ``X | None``."""
    return type(None) in typing.get_args(_hint(chain))


def _presence_tests(test):
    """The attribute chains a condition tests, or raise AssertionError when it tests anything but presence."""
    if isinstance(test, nodes.And):
        return _presence_tests(test.left) + _presence_tests(test.right)
    if isinstance(test, nodes.Not) and isinstance(test.node, nodes.Test) and test.node.name == "none":
        test = test.node.node
    chain = _chain(test)
    assert chain is not None, f"line {test.lineno}: a condition on something else than a part of ctx"
    return [chain]


def _source(template):
    env = environment()
    return env.parse(env.loader.get_source(env, template)[0])


def _imported_macros(tree):
    """{alias: the macro names of the template ``{% import "..." as alias %}`` imports} of a parsed template."""
    return {node.target: {m.name for m in _source(node.template.value).find_all(nodes.Macro)}
            for node in tree.find_all(nodes.Import)}


def _is_macro_call(node, macros):
    """True when ``node`` calls a macro of an imported template (``alias.macro(...)``) with constants or ``ctx``
    fields only: laying out code the caller names, no decision (a call of anything else, or an argument computed
    in the template, is False)."""
    callee = node.node
    if not (isinstance(callee, nodes.Getattr) and isinstance(callee.node, nodes.Name)
            and callee.attr in macros.get(callee.node.name, ())):
        return False
    values = list(node.args) + [k.value for k in node.kwargs]
    return not (node.dyn_args or node.dyn_kwargs) and all(
        isinstance(v, nodes.Const) or _chain(v) is not None for v in values)


@pytest.mark.parametrize("template", ALL_TEMPLATES)
def test_the_templates_test_only_the_presence_of_optional_parts(template):
    """No computing in a template: every ``if`` tests whether an optional part is present, the only names are
    ``ctx``, loop variables, imported macro templates and a macro's parameters, and the only calls are of an
    imported macro with constants or ``ctx`` fields."""
    tree = _source(template)
    macros = _imported_macros(tree)
    computed = [n for n in tree.find_all((nodes.CondExpr, nodes.Filter, nodes.BinExpr, nodes.Compare, nodes.Call,
                                          nodes.Concat, nodes.UnaryExpr))
                if not isinstance(n, (nodes.And, nodes.Not)) and not (isinstance(n, nodes.Call)
                                                                      and _is_macro_call(n, macros))]
    assert not computed, f"{template}: computes in the template (line {computed[0].lineno})"
    chains = [c for node in tree.find_all(nodes.If) for c in _presence_tests(node.test)]
    for chain in chains:
        assert _optional(chain), f"{template}: ctx.{'.'.join(chain)} is not an optional part"
    names = {n.name for n in tree.find_all(nodes.Name) if n.ctx == "load"}
    loops = {n.name for f in tree.find_all(nodes.For) for n in f.target.find_all(nodes.Name)} | {
        f.target.name for f in tree.find_all(nodes.For) if isinstance(f.target, nodes.Name)}
    parameters = {a.name for m in tree.find_all(nodes.Macro) for a in m.args}
    assert names - loops - set(macros) - parameters == {"ctx"}, names - loops - set(macros) - parameters


def test_a_macro_call_passes_only_constants_and_ctx_fields():
    """The macro exception of the presence-only rule is narrow: a computed argument, or a call of something that
    is not an imported macro, is still computing in the template."""
    env = environment()
    macros = {"rk4": {"period_body"}}

    def call(text):
        return next(env.parse(text).find_all(nodes.Call))

    assert _is_macro_call(call('{{ rk4.period_body(x="x", dt=ctx.controller.dt) }}'), macros)
    assert not _is_macro_call(call('{{ rk4.period_body(x="x" ~ "y") }}'), macros)
    assert not _is_macro_call(call('{{ rk4.period_body(dt=ctx.controller.dt | upper) }}'), macros)
    assert not _is_macro_call(call('{{ rk4.other(x="x") }}'), macros)
    assert not _is_macro_call(call('{{ ctx.controller.dt.upper() }}'), macros)


#: The examples' templates that index derive's plant state x (and the RK4 macro they share).
PLANT_TEMPLATES = ["export/main.c.jinja", "export/main_lqg.c.jinja", "export/hardware_gate.c.jinja",
                   "export/integration/board_qemu.c.jinja", "export/rk4.c.jinja"]
#: A literal index or size of a plant state array of the examples (the state, the RK4 stages, the derivative) or
#: of the lqg law's measurement vector y (its order: ``ctx.lqg.law.y``).
_PLANT_LITERAL = re.compile(r"\b(?:x|xt|xn|xdot|board_x|k[1-4]|y)\[\s*\d+\s*\]")


@pytest.mark.parametrize("template", PLANT_TEMPLATES)
def test_every_plant_index_an_example_prints_comes_from_the_plant_record(template):
    """Issue 18, item 3: derive decides the plant state order once (``plant_state_names``); the examples index x,
    size its arrays and name the CSV columns through ``ctx.controller.plant`` (no ``x[0]`` or CSV header typed in a
    template)."""
    text = (Path(TEMPLATES_DIR) / template).read_text()
    assert not _PLANT_LITERAL.findall(text), (template, sorted(set(_PLANT_LITERAL.findall(text))))
    assert "theta,theta_d" not in text and "theta_d,phi" not in text
    assert template == "export/rk4.c.jinja" or "ctx.controller.plant." in text


def test_the_lqg_examples_measurements_follow_the_laws_order(exported):
    """``ctx.lqg.law.y`` is the index of each measurement as the lqg header's enum gives it (the default hardware
    has a gyro: all three present)."""
    from enuvo_gen.c_names import c_name

    _, ctx = exported["lqg"]
    law = ctx.lqg.law
    enum = {name: value for name, value, _ in law.meas_enum}
    assert law.y.theta_d is not None and len(enum) == law.n_meas == 3
    for name in ("theta", "phi", "theta_d"):
        assert getattr(law.y, name) == enum[c_name("index", "lqg", "meas", name)], name


def test_the_plant_record_is_derives_order():
    from enuvo_gen.conventions import packaged_conventions

    names = packaged_conventions().plant_state_names
    plant = export_context.plant_order(names)
    assert [getattr(plant, n) for n in names] == list(range(len(names))) == list(plant.indices)
    assert [getattr(plant.column, n) for n in names] == list(range(1, len(names) + 1)) and plant.size == len(names)
    assert plant.csv_names.split(",") == list(names)
    with pytest.raises(TypeError):
        export_context.plant_order(names + ("psi",))
    with pytest.raises(TypeError):
        export_context.plant_order(names[:-1])


def test_the_examples_follow_the_plant_record(exported):
    """Render the examples with another plant order: the indices, the CSV header and the log columns follow it
    (a template that typed derive's order would not)."""
    folder, ctx = exported["lqg"]
    assert render_export("export/main_lqg.c.jinja", ctx) == (folder / "main.c").read_text()
    names = ("phi", "phi_d", "theta", "theta_d")
    other = dataclasses.replace(ctx, controller=dataclasses.replace(ctx.controller,
                                                                    plant=export_context.plant_order(names)))
    main = render_export("export/main_lqg.c.jinja", other)
    assert "x[2] = (example_real_t)(a[0] *" in main and "x[3] = (example_real_t)a[3];" in main
    assert 'printf("t,phi,phi_d,theta,theta_d,u,status\\n")' in main
    assert "(double)t, (double)x[0], (double)x[1], (double)x[2], (double)x[3], (double)u" in main
    board = render_export("export/integration/board_qemu.c.jinja", other)
    assert "fabs((double)board_log[k][3]) > max_theta" in board and "board_x[0] / " in board


@pytest.mark.parametrize("template", ALL_TEMPLATES)
def test_every_field_a_template_names_is_a_field_of_its_record(template):
    """Static: each ``ctx.a.b...`` chain of the template resolves through the records' type hints (a template that
    names a field no record has is caught here for every mode, also those no test exports)."""
    chains = {c for node in _source(template).find_all(nodes.Getattr) if (c := _chain(node)) is not None}
    assert chains
    for chain in chains:
        _hint(chain)


def test_a_template_naming_an_unknown_field_fails_with_one_line(exported, tmp_path):
    """At render time: the strict sandboxed environment refuses an attribute the record lacks (no empty text)."""
    folder, ctx = exported["lqg"]
    override = tmp_path / "export"
    override.mkdir()
    text = (Path(TEMPLATES_DIR) / "export" / "lqg.h.jinja").read_text()
    assert render_template("export/lqg.h.jinja", template_namespace(ctx)) == (folder / "enuvo_lqg.h").read_text()
    (override / "lqg.h.jinja").write_text(text.replace("ctx.lqg.law.n_meas_macro", "ctx.lqg.law.n_meas_macr", 1))
    with pytest.raises(TemplateError, match="n_meas_macr"):
        render_template("export/lqg.h.jinja", template_namespace(ctx), templates_dir=str(tmp_path))
    (override / "lqg.h.jinja").write_text(text.replace("ctx.lqg.law.guard", "l.guard", 1))   # the old short name
    with pytest.raises(TemplateError, match="'l' is undefined"):
        render_template("export/lqg.h.jinja", template_namespace(ctx), templates_dir=str(tmp_path))


def test_a_build_refuses_a_file_added_twice():
    base = BuildPart(CSources(("a.c",), ("a.o",)), CSources(("main.c",), ("main.o",)), (), (ExportFile("a.c", "a"),))
    more = build_with(base, BuildAddition(files=(ExportFile("b.c", "b"),), library_sources=("b.c",), headers=("b.h",)))
    assert more.library == CSources(("a.c", "b.c"), ("a.o", "b.o")) and more.extra_headers == ("b.h",)
    assert [f.name for f in more.files] == ["a.c", "b.c"] and base.library.sources == ("a.c",)
    with pytest.raises(ValueError, match="b.c is added twice"):
        build_with(more, BuildAddition(files=(ExportFile("b.c", "again"),)))


def test_c_rows_end_with_a_comma_but_the_last():
    rows = c_rows([["1.0", "2.0"], ["3.0", "4.0"], ["5.0", "6.0"]])
    assert [(r.cells, r.end) for r in rows] == [("1.0, 2.0", ","), ("3.0, 4.0", ","), ("5.0, 6.0", "")]
    assert c_rows([]) == () and c_list(["a"]) == "a"


def test_jinja_reads_the_records_fields_in_the_sandbox():
    part = ExportFile("x.c", "a file")
    env = jinja2.sandbox.ImmutableSandboxedEnvironment(undefined=jinja2.StrictUndefined)
    assert env.from_string("{{ f.name }}: {{ f.description }}").render(f=part) == "x.c: a file"
