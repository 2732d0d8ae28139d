"""The ``enuvo-gen export-c`` command: the parsed options to the export pipeline (export/pipeline.py), the folder
printed. It sits above export/ and certify/ (``--certify N`` runs certify on what the export's gate ran, and
certify runs the export pipeline's steps), like the other ``*_cmd`` modules above what they call."""
import argparse

from .io.cache import command_cache
from .certify.command import local_cores
from .certify.export_line import certifier
from .errors import UsageError
from .export.modes import ExportRequest, resolve_mode
from .export.pipeline import export

__all__ = ["run_export"]


def run_export(args: argparse.Namespace) -> int:
    """CLI entry point of ``enuvo-gen export-c``."""
    request = ExportRequest(params_path=args.params, precision=args.precision, rate=args.rate,
                            mode=resolve_mode(args.mode, args.gains), saturation=args.saturation, gains=args.gains,
                            allow_unstable=args.allow_unstable, driver=args.driver, integral=args.integral,
                            cautious=args.cautious, box=tuple(args.box),
                            coulomb=args.coulomb)
    if args.certify is not None and request.mode != "lqg":
        raise UsageError(f"--certify {args.certify}: certify runs the lqg export's gate program; mode "
                         f"{request.mode} is the paper's structure")
    certify = None if args.certify is None else certifier(args.certify, local_cores(), args.params)
    out = export(args.out, request, command_cache(args), certify)
    print(f"wrote {out}")
    return 0
