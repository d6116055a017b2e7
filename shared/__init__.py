"""mimic's pure library: learning (LP kernel densities, hybrid models), filtering, simulations' pure parts.

Only numpy, scipy, highspy and msgpack are imported here; processes and I/O live in ``services``.
"""
