"""enuvo-gen: verified models and firmware from the e-nuvo-wheel adaptive backstepping paper."""

__version__ = "0.1.0"
__all__ = ["__version__"]

# Shipped data (templates, the paper's parameter file, the default generated model) is found through
# importlib (enuvo_gen.io.resources), never relative to a source checkout.


def _no_bytecode_under_a_file_size_limit() -> None:
    """Write no bytecode in a process with a file-size limit (``ulimit -f``). CPython's import writes a module's
    ``.pyc`` with one unchecked raw ``write`` (``importlib._bootstrap_external._write_atomic``): under the limit
    that write is short, the cut file is renamed into ``__pycache__`` anyway, and every later run of enuvo-gen
    fails to import that module ("marshal data too short"), seen with a 20 KiB limit. The modules enuvo-gen
    imports later (most of them: its commands import what they use) are then compiled in memory instead."""
    import sys

    try:
        import resource
    except ImportError:   # not POSIX: no such limit
        return
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY:
        sys.dont_write_bytecode = True


_no_bytecode_under_a_file_size_limit()
