"""export-c: the drop-in C controller package (pipeline.py runs it; modes.py holds each mode's decisions)."""

__all__: list[str] = []
