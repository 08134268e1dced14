"""Pure-Python references of the closed loop, built from the same scenario data as the FMUs:
a continuous-time solution (scipy solve_ivp, tight tolerances) and a monolithic fixed-step
loop with exactly the co-simulation's discretisation."""
