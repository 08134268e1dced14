"""Pure models of the teleoperation plant: robots, interaction forces, signal profiles."""
