"""SUMO co-simulation: the on-ramp plant, ramp metering and the closed-loop runner."""
