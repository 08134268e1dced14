"""fmpy-based master algorithm for FMI 2.0 and 3.0 co-simulation (mixed too): systems as data, runs,
metrics, CLI."""
