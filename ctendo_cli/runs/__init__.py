"""Application layer: whole runs wired from the stages, the simulators and the devices."""
