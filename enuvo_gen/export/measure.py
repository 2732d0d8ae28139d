"""export-c's size and stack measurement of the exported controller (host gcc and, for float, Cortex-M4F)."""
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

from ..c_names import precision_named
from ..io.compile_memo import compile_memoised, toolchain
from ..errors import CompileError
from .config import ARM_FLAGS

__all__ = ["measure"]


def measure(folder: Path, precision: str, names: Mapping[str, str]) -> list[dict[str, Any]]:
    """Object sizes and the step function's stack use of ``names["controller_c"]`` in ``folder`` (its object
    ``names["controller_o"]``, its step function ``names["step"]``), host gcc -O2 and (float) Cortex-M4F -O2.

    Returns a list of dicts (target, compiler, text, data, bss, stack) for every compiler present;
    the figures depend only on the sources and the compiler version (deterministic).
    """
    targets: list[tuple[str, str, tuple[str, ...]]] = [("host (x86-64)", "gcc", ())]
    if precision_named(precision).m4f_hardware:
        targets.append(("Cortex-M4F", "arm-none-eabi-gcc", ARM_FLAGS))
    rows: list[dict[str, Any]] = []
    su = str(Path(names["controller_o"]).with_suffix(".su"))
    for target, cc, flags in targets:
        size_tool = "size" if cc == "gcc" else "arm-none-eabi-size"
        chain = toolchain(cc) if shutil.which(size_tool) is not None else None
        if chain is None:
            continue
        # the objects and their .su by everything the compile reads (io/compile_memo.py): a warm export
        # runs no compiler; names relative to the folder, as the key must not hold its path
        done = compile_memoised(chain, ["-std=c99", "-O2", *flags, "-fstack-usage", "-c", names["controller_c"]],
                                folder, [names["controller_o"], su], link=False)
        # (a compiler that could not write its output raised in compile_memoised, naming the file)
        if done.returncode != 0 and cc != "gcc":   # an optional cross compiler without its C library
            print(f"enuvo-gen export-c: note: {cc} cannot compile the controller (is its C library "
                  f"installed?); the {target} size measurement is skipped", file=sys.stderr)
            continue
        if done.returncode != 0:
            raise CompileError(f"{cc} failed on the exported controller", done.stderr)
        with tempfile.TemporaryDirectory() as tmp:
            obj = done.write(Path(tmp), names["controller_o"], 0o600)
            size = subprocess.run([size_tool, str(obj)], capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
        stack = "not reported"
        for line in done.files[su].decode().splitlines():
            if f":{names['step']}\t" in line:
                stack = " ".join(line.split("\t")[1:])
        version = chain.dumpversion
        rows.append({"target": target, "compiler": f"{cc} {version}", "text": text, "data": data, "bss": bss,
                     "stack": stack})
    return rows
