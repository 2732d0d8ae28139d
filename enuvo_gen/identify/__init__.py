"""Identification of a robot from logged runs (beyond the paper, docs/identify.md): the log format, bench estimators."""
