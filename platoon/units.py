"""Unit conversions. Inside the project everything is SI; km/h exists only in plots and pages."""

KMH_PER_MPS = 3.6
G_MPS2 = 9.80665  # standard gravity


def kmh_to_mps(speed_kmh: float) -> float:
    return speed_kmh / KMH_PER_MPS


def mps_to_kmh(speed_mps: float) -> float:
    return speed_mps * KMH_PER_MPS
