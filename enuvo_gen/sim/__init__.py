"""Runtime half: simulator and controllers built on generated/ (no SymPy)."""
