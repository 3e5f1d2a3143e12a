"""Experiments of many runs (``platoon-experiment``), the layer above the simulator: parameter
sweeps on a Dask cluster (``sweep``) and the string-stability analysis."""
