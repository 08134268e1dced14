"""Studies built on the co-simulation: the paper reproduction (and, later, sweeps)."""
