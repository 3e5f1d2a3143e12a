"""Analysis beside the simulation: the linearised platoon's frequency-domain string
stability, and the identification of a simulated car's calibration."""
