"""The numerics: COO assembly, the Newton (SNES) solve, time steppers and step controllers, preconditioners."""
