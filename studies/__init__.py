"""Studies built on the co-simulation: the paper reproduction, sweeps and stability boundaries,
the sampling and delay study, the transparency-stability frontier, hybrid matrices."""
