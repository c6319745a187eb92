"""Physics terms of the particle equations, one module per family (see rates.py for the sum)."""
