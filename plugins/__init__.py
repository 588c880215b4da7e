"""Built-in Gossamer plugins."""

import gossamer  # noqa: F401  (sets numba's vector width before the kernels here compile)
