"""Emit stage: SymPy model -> CasADi functions and C sources in generated/."""
