"""Spherical harmonics (placeholder until the SH core lands)."""
