"""fmpy-based master algorithm for FMI 2.0 co-simulation: systems as data, runs, metrics, CLI."""
