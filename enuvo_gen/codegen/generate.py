"""generate_all(out_dir): every artefact of generated/, written atomically; check = generate and diff."""
import argparse
import hashlib
import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from ..errors import OutputError, StaleError
from ..io.atomic import check_folder, clean_debris, replace_folder
from ..io.cache import cached, command_cache
from ..io.trusted import make_private_dir, private_dir_problem, private_file_problem
from ..params import check_float_build

if TYPE_CHECKING:
    from ..io.atomic import FolderWriter
    from ..io.cache import SymbolicCache
    from ..params import Parameters

__all__ = ["GenerateConfig", "render_c", "render_all", "generate_all", "check", "stale_report", "run_generate", "run_check",
           "DEFAULT_OUT", "MANIFEST", "regenerate_command"]

#: Default output folder: ``generated`` in the current folder (in the checkout: the committed generated/).
DEFAULT_OUT = Path("generated")


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate from: the parameter file, an optional template override folder, and an optional
    :class:`enuvo_gen.io.cache.SymbolicCache` for the parameter-independent symbolic work (None: none)."""

    params_path: str | None = None
    templates_dir: str | None = None
    cache: "SymbolicCache | None" = None
    #: The file already loaded (by the caller: export-c, or a design held in memory); None: read ``params_path``
    #: once, in :func:`_prepared`. Everything generated from one config reads this one object.
    parameters: "Parameters | None" = None


def _sha256(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


def _prepared(config: GenerateConfig) -> tuple[Any, Any, Any]:
    """(model, params, specs): the checked derivation at the parameter file, ready to print (the file is read
    here, once per generation, unless ``config.parameters`` holds it already)."""
    from .specs import build_specs      # SymPy (derive/): loaded only when a generation runs

    from ..numbers import checked_model, derived_functions, load_derive_side      # SymPy, as above

    params = config.parameters if config.parameters is not None else load_derive_side(config.params_path)
    model = checked_model(params, config.cache)
    check_float_build(params, derived_functions(model, config.cache))  # generated/ always holds the float C too
    return model, params, build_specs(model)


def render_c(config: GenerateConfig = GenerateConfig()) -> dict[str, bytes]:
    """Only the C sources of a generation ({"c/...", "c_float/...": bytes}): what export-c ships, without
    the CasADi functions and the derivation report (the whole verification) that render_all adds."""
    from .controller_config import controller_config      # SymPy (derive/): loaded only when a generation runs

    model, params, specs = _prepared(config)
    return _render_c(specs, model, params, controller_config(model, params), config)[0]


def render_all(config: GenerateConfig = GenerateConfig()) -> dict[str, bytes]:
    """Return {relative path: bytes} of every generated file (nothing is written)."""
    from .controller_config import controller_config, controller_config_json      # SymPy (derive/), as above

    from ..report import report_text      # SymPy (derive/), as above

    model, params, specs = _prepared(config)
    files: dict[str, bytes] = {}
    # C sources first: a broken template fails before any other work.
    config_dict = controller_config(model, params)   # once: its g(0) is a SymPy substitution
    floor_specs = _floor_specs(config.cache)   # beyond the paper: the real-floor plant (docs/floor.md)
    c_files, templates_used = _render_c(specs, model, params, config_dict, config, floor_specs)
    files.update(c_files)
    files.update(_casadi_files(tuple(specs) + tuple(floor_specs), config.cache))
    files["controller_config.json"] = controller_config_json(model, params, config_dict)
    files["derivation_report.md"] = report_text(params, config.cache).encode("utf-8")
    files["manifest.json"] = _manifest(files, params, templates_used)
    return files


def _casadi_files(specs: Any, cache: "SymbolicCache | None") -> dict[str, bytes]:
    """{"casadi/<name>.casadi": bytes} of every spec. They do not depend on the numbers (p is an input), so
    with a cache they are served from an entry named for the CasADi version and the translation code
    (derive/ and the specs are in the cache's key): a warm run neither translates nor imports CasADi."""
    from .casadi_functions import casadi_file_name      # CasADi, SymPy (derive/): a generation only

    names = sorted(f"casadi/{casadi_file_name(spec)}" for spec in specs)

    def build() -> dict[str, bytes]:
        from .casadi_functions import casadi_file_bytes, casadi_function      # CasADi, SymPy: a cold cache only

        # In memory (CasADi's own Function.save writes a file it never checks: a full disk cut it silently).
        out = {f"casadi/{casadi_file_name(spec)}": casadi_file_bytes(casadi_function(spec)) for spec in specs}
        problem = _casadi_files_problem(out, names)
        if problem is not None:
            raise RuntimeError(f"internal error: CasADi serialised {problem}")
        return out

    if cache is None:
        return build()
    from importlib.resources import files as package_files

    code = package_files("enuvo_gen").joinpath("codegen")
    digest = hashlib.sha256(f"casadi {_casadi_version()}".encode())
    for name in ("casadi_functions.py", "casadi_translate.py"):
        digest.update(hashlib.sha256(code.joinpath(name).read_bytes()).digest())
    return cached(cache, f"casadi-{digest.hexdigest()[:16]}", build,
                  valid=lambda value: _casadi_files_problem(value, names) is None)


def _casadi_files_problem(value: object, names: "list[str]") -> str | None:
    """Why ``value`` is not the CasADi files ``names`` ({name: bytes}, each a whole serialisation), or None.

    A whole serialisation ends where CasADi's serialiser ends it; a cut one does not decode. The check is
    structural and cheap (no CasADi import on a warm run): each entry present, non-empty, and the text of the
    serialiser's alphabet (CasADi encodes its stream as the letters a-p)."""
    if not isinstance(value, dict) or sorted(value) != names:
        return "another set of files"
    for name in names:
        blob = value[name]
        if not isinstance(blob, bytes) or not blob or blob.strip(_CASADI_ALPHABET):
            return f"{name}: empty or not a CasADi serialisation"
    return None


#: The bytes of CasADi's serialised stream (each byte as two letters of a-p).
_CASADI_ALPHABET = bytes(range(ord("a"), ord("p") + 1))


def _floor_specs(cache: "SymbolicCache | None") -> Any:
    """Beyond the paper: the real-floor plant's specs (codegen/specs.py:build_floor_specs), from the cache's
    ``floor-specs`` entry when there is one (derive/ is in its key)."""
    from .specs import build_floor_specs      # SymPy (derive/): only a cold cache builds the floor's specs

    return cached(cache, "floor-specs", build_floor_specs)


def _casadi_version() -> str:
    """The installed CasADi's version, without importing CasADi: from the name of the one
    ``casadi-<version>.dist-info`` folder beside the package (the wheel layout), else through
    importlib.metadata (which costs its own imports, email's parser among them), else CasADi's own."""
    import importlib.util

    spec = importlib.util.find_spec("casadi")
    if spec is not None and spec.origin is not None:
        site = Path(spec.origin).parent.parent
        found = [p.name.removesuffix(".dist-info") for p in site.glob("casadi-*.dist-info")]
        if len(found) == 1 and found[0].count("-") == 1:
            return found[0].removeprefix("casadi-")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("casadi")
    except PackageNotFoundError:
        import casadi

        return str(getattr(casadi, "__version__", "unknown"))


def _render_c(specs: Any, model: Any, params: Any, config_dict: dict[str, Any],
              config: GenerateConfig, floor_specs: Any = ()) -> tuple[dict[str, bytes], dict[str, dict[str, str]]]:
    """render_c_sources (and, given ``floor_specs``, render_floor_sources: generate's real-floor plant, not
    export-c's); with a cache, the printed C bodies (they depend on the derivation only, not on the numbers or
    the templates) are served from its ``c-bodies`` entry, and the templates each template uses (they depend
    on its text only) from its ``template-references-<Jinja version>`` entry; both are stored there when they
    grew."""
    import jinja2

    from .c_sources import render_c_sources, render_floor_sources      # SymPy (derive/), Jinja2: a render only

    def render(bodies: Any = None, references: Any = None) -> tuple[dict[str, bytes], dict[str, dict[str, str]]]:
        files, used = render_c_sources(specs, model, params, config_dict, config.templates_dir, bodies=bodies,
                                       references=references)
        if floor_specs:
            floor_files, floor_used = render_floor_sources(floor_specs, params, config.templates_dir,
                                                           bodies=bodies, references=references)
            files, used = files | floor_files, used | floor_used
        return files, used

    if config.cache is None:
        return render()
    names = ("c-bodies", f"template-references-{jinja2.__version__}")
    bodies, references = (_stored_memo(config.cache, name) for name in names)
    before = (set(bodies), set(references))
    with _compiled_templates(config.cache, config.templates_dir):
        result = render(bodies, references)
    for name, memo, keys in zip(names, (bodies, references), before):
        if memo.keys() != keys:
            config.cache.put(name, dict(memo))
    return result


def _stored_memo(cache: "SymbolicCache", name: str) -> dict[Any, Any]:
    """A copy of the dict the cache holds as ``name`` (a memo to read and fill), or an empty one."""
    found, stored = cache.lookup(name)
    return dict(stored) if found and isinstance(stored, dict) else {}


@contextmanager
def _compiled_templates(cache: "SymbolicCache", templates_dir: str | None) -> Iterator[None]:
    """Jinja's own bytecode cache in the cache folder while rendering: a template is compiled to Python
    once, not in every process (Jinja keys each entry by the template's name and the checksum of its
    source, so an edited or overriding template misses). The environment is restored afterwards."""
    import jinja2

    from .jinja_env import environment      # Jinja2: only a render or a --templates check loads it

    if cache.untrusted is not None:      # marshalled code is code: never from a folder others can write
        yield
        return

    class Bytecode(jinja2.FileSystemBytecodeCache):
        """Loads an entry only from a private folder and a private regular file (as the pickles of the cache);
        creates the folder 0700."""

        def load_bytecode(self, bucket: jinja2.bccache.Bucket) -> None:
            if private_dir_problem(self.directory) or private_file_problem(self._get_cache_filename(bucket)):
                return                   # missing, or not private: compile afresh
            super().load_bytecode(bucket)

        def dump_bytecode(self, bucket: jinja2.bccache.Bucket) -> None:
            try:
                if make_private_dir(self.directory) is None:
                    super().dump_bytecode(bucket)   # a 0600 temporary file renamed into place
            except OSError:   # a folder that cannot be written only costs the next run the compilation
                pass

    env = environment(templates_dir)
    before = env.bytecode_cache
    env.bytecode_cache = Bytecode(str(cache.directory / "jinja"))
    try:
        yield
    finally:
        env.bytecode_cache = before


def _manifest(files: dict[str, bytes], params: Any, templates_used: Any) -> bytes:
    """Provenance: hash of every file, the tool version, the parameter file and each template.

    ``file_templates`` says which templates rendered which file, so ``check`` can tell a hand
    edit from a changed parameter file or template.
    """
    templates = {}
    for used in templates_used.values():
        templates.update(used)
    manifest = {
        "generator": "enuvo-gen",
        "version": __version__,
        "parameter_file_sha256": params.sha256,
        "regenerate": "enuvo-gen generate",
        "files": {name: _sha256(files[name]) for name in sorted(files)},
        "templates": {name: templates[name] for name in sorted(templates)},
        "file_templates": {name: sorted(templates_used[name]) for name in sorted(templates_used)},
    }
    return (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()


#: The file that marks a folder as a generation of enuvo-gen (only such a folder is ever replaced).
MANIFEST = "manifest.json"


def _check_templates(config: GenerateConfig) -> None:
    """A --templates folder that does not exist is an error before any derivation work."""
    if config.templates_dir is not None:
        from .jinja_env import environment      # Jinja2: only a render or a --templates check loads it

        environment(config.templates_dir)


def generate_all(out_dir: "str | Path" = DEFAULT_OUT, config: GenerateConfig = GenerateConfig()) -> list[str]:
    """Render everything, then swap it into ``out_dir`` in one step (:mod:`enuvo_gen.io.atomic`).

    ``out_dir`` must be new, empty or a previous generation (its manifest.json, every file listed there);
    anything else is refused with :class:`~enuvo_gen.errors.OutputError` before any work. A failure leaves
    ``out_dir`` untouched.
    """
    out_dir = Path(os.path.abspath(out_dir))
    clean_debris(out_dir, MANIFEST)
    check_folder(out_dir, MANIFEST, "a previous generation of enuvo-gen")
    _check_templates(config)
    files = render_all(config)  # raises before anything is written

    def fill(writer: "FolderWriter") -> None:
        for name in sorted(files):
            if name != MANIFEST:
                writer.write(name, files[name])
        writer.write(MANIFEST, files[MANIFEST])  # last: a folder with a manifest is complete

    replace_folder(out_dir, MANIFEST, fill, "a previous generation of enuvo-gen")
    return sorted(files)


def check(out_dir: "str | Path" = DEFAULT_OUT, config: GenerateConfig = GenerateConfig()) -> list[str]:
    """Names of files that differ from a fresh generation (missing, changed or extra)."""
    return [name for name, _ in stale_report(out_dir, config)]


def _read_manifest(out_dir: "str | Path") -> dict[str, Any]:
    try:
        return json.loads((Path(out_dir) / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _stale_reason(name: str, blob: bytes, old: dict[str, Any], fresh: dict[str, Any]) -> str:
    """Why the file ``name`` (bytes ``blob`` on disk) differs from a fresh generation."""
    recorded = old.get("files", {}).get(name)
    if recorded is None:
        return "not in the recorded manifest"
    if _sha256(blob) != recorded:
        return "hand edit (differs from the hash its manifest records)"
    reasons = []
    if old.get("parameter_file_sha256") != fresh.get("parameter_file_sha256"):
        reasons.append("parameter file changed")
    for template in fresh.get("file_templates", {}).get(name, []):
        if old.get("templates", {}).get(template) != fresh["templates"][template]:
            reasons.append(f"template {template} changed")
    if old.get("version") != fresh.get("version"):
        reasons.append(f"tool version {old.get('version')} -> {fresh.get('version')}")
    return ", ".join(reasons) or "generator output changed"


def stale_report(out_dir: "str | Path" = DEFAULT_OUT,
                 config: GenerateConfig = GenerateConfig()) -> list[tuple[str, str]]:
    """[(name, reason)] for every file that differs from a fresh generation, sorted by name."""
    _check_templates(config)
    files = render_all(config)
    out_dir = Path(out_dir)
    old = _read_manifest(out_dir)
    fresh = json.loads(files["manifest.json"])
    stale = _differing_files(files, out_dir, old, fresh) + _extra_files(files, out_dir)
    stale += _manifest_mismatches(out_dir, old, {name for name, _ in stale})
    return sorted(stale)


def _differing_files(files: dict[str, bytes], out_dir: Path, old: dict[str, Any],
                     fresh: dict[str, Any]) -> list[tuple[str, str]]:
    """[(name, reason)] of each freshly rendered file that is missing from ``out_dir`` or differs there."""
    stale = []
    for name in sorted(files):
        path = out_dir / name
        if not path.is_file():
            stale.append((name, "missing"))
            continue
        blob = path.read_bytes()
        if blob != files[name]:
            reason = "differs" if name == "manifest.json" else _stale_reason(name, blob, old, fresh)
            stale.append((name, reason))
    return stale


def _extra_files(files: dict[str, bytes], out_dir: Path) -> list[tuple[str, str]]:
    """[(name, reason)] of each file in ``out_dir`` that the generation does not write."""
    stale = []
    if out_dir.is_dir():
        for path in sorted(out_dir.rglob("*")):
            rel = path.relative_to(out_dir).as_posix()
            if path.is_file() and rel not in files:
                stale.append((rel, "not generated (extra file)"))
    return stale


def _manifest_mismatches(out_dir: Path, old: dict[str, Any], named: set[str]) -> list[tuple[str, str]]:
    """[(name, reason)] of each file, not already ``named``, whose bytes differ from the hash its own manifest
    ``old`` records."""
    # Each file also against the hash its own manifest records: a folder is checked by what it vouches for, not
    # only by what this run renders (a render served from a cache would share that cache's faults).
    stale = []
    recorded = old.get("files", {}) if isinstance(old.get("files"), dict) else {}
    for name, digest in sorted(recorded.items()):
        path = out_dir / str(name)
        if name not in named and name != MANIFEST and path.is_file() and _sha256(path.read_bytes()) != digest:
            stale.append((name, "differs from the hash its manifest records"))
    return stale


def _config(args: argparse.Namespace) -> GenerateConfig:
    return GenerateConfig(params_path=args.params, templates_dir=getattr(args, "templates", None),
                          cache=command_cache(args))


def regenerate_command(args: argparse.Namespace, out: "str | Path") -> str:
    """The exact ``enuvo-gen generate`` command line that regenerates ``out`` with the same inputs."""
    import shlex

    parts = ["enuvo-gen", "generate", "--out", str(out)]
    if args.params:
        parts += ["--params", str(args.params)]
    if getattr(args, "templates", None):
        parts += ["--templates", str(args.templates)]
    return shlex.join(parts)


def run_generate(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_OUT
    names = generate_all(out, _config(args))
    print(f"wrote {out}{os.sep} ({len(names)} files)")
    return 0


def run_check(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_OUT
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a folder")
    if not out.is_dir():
        raise StaleError(f"{out}: folder does not exist; run '{regenerate_command(args, out)}'")
    stale = stale_report(out, _config(args))
    if stale:
        for name, reason in stale:
            print(f"stale: {name} ({reason})", file=sys.stderr)
        raise StaleError(f"{len(stale)} file(s) in {out} differ from a fresh generation; "
                         f"run '{regenerate_command(args, out)}'")
    print(f"{out}: up to date")
    return 0
