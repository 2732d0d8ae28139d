"""The ``enuvo-gen export-c`` command: the parsed options to :func:`export/pipeline.export_c`, the folder printed."""
import argparse

from ..cache import command_cache
from .pipeline import export_c

__all__ = ["run_export"]


def run_export(args: argparse.Namespace) -> int:
    """CLI entry point of ``enuvo-gen export-c``."""
    out = export_c(args.out, params_path=args.params, precision=args.precision, rate=args.rate, mode=args.mode,
                   saturation=args.saturation, gains=args.gains, allow_unstable=args.allow_unstable,
                   cache=command_cache(args), driver=args.driver, integral=args.integral,
                   cautious=args.cautious, box=tuple(args.box))
    print(f"wrote {out}")
    return 0
