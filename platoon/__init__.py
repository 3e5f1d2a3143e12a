"""platoon: cooperative adaptive cruise control for vehicle platoons.

After Cantas, Gelbal, Guvenc, Aksun Guvenc, "Cooperative Adaptive Cruise Control Design and
Implementation" (Ohio State): constant time-headway spacing, PD on the spacing error with the
predecessor's acceleration fed forward through F(s) = (tau s + 1)/(h s + 1), and a gain-scheduled
PI low-level controller that turns desired acceleration into throttle and brake.
"""

__version__ = "0.1.0"

from platoon import native as _native

_native.install_guard()  # before any compiled module is imported (platoon/native.py)
