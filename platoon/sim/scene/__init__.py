"""What the platoon drives through: roads with lanes, traffic, human driver models, the
leader's profiles and the scenario registry that puts them together."""
