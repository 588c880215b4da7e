"""Slender-body drag: nonlocal hydrodynamics of the threads and the spider (Lighthill 1976)."""
