"""The world both backends step: the cars' plants, the leader, the kit time-outs, and the
sensors that read the scene (radar, camera, and the surroundings on a road with lanes)."""
