"""The infrastructure below every other part of enuvo-gen: atomic writes and locks, trust checks on inputs, the
symbolic cache, the design store, the compile memo, the simulator's compile-and-load, shipped resources, quoting.

Nothing here imports another enuvo_gen package (only ``enuvo_gen.errors`` and the version): the derive side, the
simulator, the designs and the export all stand on it (docs/architecture.md).
"""
