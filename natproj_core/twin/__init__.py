"""The digital twin: a SUMO network from a lanelet map, simulated traffic with human habits, parked
cars, and what a recording says about interaction."""
