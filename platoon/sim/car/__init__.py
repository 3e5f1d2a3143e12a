"""The simulated car on its own: its longitudinal plant, the sensors that read its own motion
(and quantise as the DBC does), and what it does when its drive-by-wire kit times out."""
