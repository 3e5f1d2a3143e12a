"""Multi-run experiments on the simulator (``platoon-experiment``): the top layer, above
``platoon.sim``."""
