"""Kill-test driver (run as a subprocess by tests/test_kill.py, never collected by pytest).

usage: kill_driver.py SPEC.json RESULT.json

SPEC: {"root": DIR, "jobs": {NAME: {"new": [argv...], "old": [argv...] | null,
                                    "modes": {"exchange" | "two renames": "all" | [point name prefixes]}}}}
For each job, in DIR/NAME: ``new``/``old`` are enuvo-gen argv without ``--out`` (old null: the new generation with one file hand-edited,
still a generation of ours). The driver writes the old content into DIR (mode 0750), lists the fault-injection
points of a ``new`` run into DIR/NAME/work/out, and for each selected point forks a child that installs
``enuvo_gen.io.atomic.fault_hook`` to SIGKILL itself at that point. After each kill it records whether DIR holds
the old or the new content byte for byte, then runs ``new`` normally in-process and records what is left.
An export's content (design, gate, evidence: everything before its folder is written) and a generation's files are
computed once per argv and reused, and the flush to disk before the swap is skipped, for speed.
"""
import json
import os
import shutil
import signal
import stat
import sys
from pathlib import Path

from enuvo_gen.io import atomic
from enuvo_gen.cli import main


def _tree(folder):
    folder = Path(folder)
    if not folder.is_dir():
        return None
    return {p.relative_to(folder).as_posix(): p.read_bytes().hex() for p in sorted(folder.rglob("*")) if p.is_file()}


def _run(argv, out):
    with open(os.devnull, "w") as null:
        saved = sys.stdout
        sys.stdout = null
        try:
            return main([*argv, "--out", str(out)])
        finally:
            sys.stdout = saved


def main_driver(spec_path, result_path):
    spec = json.loads(Path(spec_path).read_text())
    from enuvo_gen import export_cmd as export     # run_export calls its export (export/pipeline.py)
    # An export's content (design, gate, evidence, rendering) is a pure function of its arguments and has no
    # kill point: it is computed in the first run of each argv only. Every run, that first one included, writes
    # through the real atomic.replace_folder with the same fill, and every kill point is there (the staging,
    # each file written, the swap, the removal of the old folder), as is the clean-up of an earlier kill.
    real_export, real_replace, contents = export.export, atomic.replace_folder, {}

    def export_fn(out_dir, request, cache=None, certifier=None):
        key = repr((request, certifier))            # (the cache: a new object each run)
        if key in contents:
            c = contents[key]
            return atomic.replace_folder(Path(os.path.abspath(out_dir)), c["marker"], c["fill"], c["what"],
                                         c["option"], c["hint"])

        def capture(out, marker, fill, what, option="--out", hint=""):
            contents[key] = {"marker": marker, "fill": fill, "what": what, "option": option, "hint": hint}
            return real_replace(out, marker, fill, what, option, hint)
        atomic.replace_folder = capture
        try:
            return real_export(out_dir, request, cache, certifier)
        finally:
            atomic.replace_folder = real_replace
    export.export = export_fn
    # Likewise a generation's files (render_all has no kill point: generate_all's are its debris clean-up and the
    # replace_folder that writes them): rendered once per configuration (the cache object aside, new each run).
    from dataclasses import replace

    from enuvo_gen.codegen import generate
    real_render, rendered = generate.render_all, {}

    def render_all(config=generate.GenerateConfig()):
        key = repr(replace(config, cache=None))
        if key not in rendered:
            rendered[key] = real_render(config)
        return rendered[key]
    generate.render_all = render_all
    exchange = atomic._exchange
    # The flush to disk before the swap (syncfs) guards against power loss, not process kills, and waits for
    # every other writer on a shared machine: skipped here for speed, it has no kill point of its own.
    atomic._sync_tree = lambda folder: None
    results = {}
    for name, job in spec["jobs"].items():
        root = Path(spec["root"]) / name
        (root / "work").mkdir(parents=True)
        out, ref_old, ref_new = root / "work" / "out", root / "ref_old", root / "ref_new"
        assert _run(job["new"], ref_new) == 0
        if job["old"] is None:
            shutil.copytree(ref_new, ref_old)
            with open(ref_old / "c" / "enuvo_model.c", "ab") as fh:
                fh.write(b"/* a hand edit */\n")
        else:
            assert _run(job["old"], ref_old) == 0
        os.chmod(ref_old, 0o750)
        old, new = _tree(ref_old), _tree(ref_new)
        assert old != new
        results[name] = {}
        for mode, wanted in job["modes"].items():
            atomic._exchange = exchange if mode == "exchange" else (lambda a, b: False)
            results[name][mode] = _cases(job, out, ref_old, old, new, wanted)
    Path(result_path).write_text(json.dumps(results, indent=1))


def _cases(spec, out, ref_old, old, new, wanted):
    work = out.parent
    points = []
    shutil.copytree(ref_old, out)
    atomic.fault_hook = points.append
    assert _run(spec["new"], out) == 0
    atomic.fault_hook = None
    selected = range(len(points)) if wanted == "all" else \
        [j for j, name in enumerate(points) if any(name.startswith(s) for s in wanted)]
    results = {"points": points, "exchange": "exchanged" in points, "cases": []}
    for j in selected:
        shutil.rmtree(out)
        shutil.copytree(ref_old, out)
        pid = os.fork()
        if pid == 0:  # the child: kill itself at point j
            seen = []

            def hook(name):
                seen.append(name)
                if len(seen) == j + 1:
                    os.kill(os.getpid(), signal.SIGKILL)
            atomic.fault_hook = hook
            try:
                _run(spec["new"], out)
            finally:
                os._exit(99)
        _, status = os.waitpid(pid, 0)
        after_kill = _tree(out)
        case = {"point": points[j], "killed": os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL,
                "after_kill": "old" if after_kill == old else "new" if after_kill == new else
                "missing" if after_kill is None else "other",
                "debris_after_kill": sorted(p.name for p in work.iterdir() if p.name != out.name)}
        rc = _run(spec["new"], out)
        case.update(rerun_rc=rc, after_rerun="new" if _tree(out) == new else "other",
                    mode_after_rerun=oct(stat.S_IMODE(out.stat().st_mode)) if out.is_dir() else None,
                    left_after_rerun=sorted(p.name for p in work.iterdir()))
        results["cases"].append(case)
    shutil.rmtree(out)
    return results


if __name__ == "__main__":
    main_driver(*sys.argv[1:3])
