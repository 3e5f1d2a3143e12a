"""Experiments of many runs (``platoon-experiment``), the top layer, above ``platoon.sim``:
parameter sweeps on a Dask cluster (``sweep``) and the string-stability analysis
(``stability``)."""
