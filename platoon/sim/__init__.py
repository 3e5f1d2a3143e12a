"""The simulator: plants, drivers and profiles, scenarios, the in-process world, metrics."""
