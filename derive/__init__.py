"""Symbolic derivation of the e-nuvo-wheel model (SymPy only; never imports enuvo_gen)."""
