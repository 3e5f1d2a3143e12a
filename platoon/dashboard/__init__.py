"""The browser dashboard (``platoon-dashboard``): a read-only FastAPI server and its static page,
live from the platoon's Zenoh network or replayed from a run's ``run.mcap``."""
