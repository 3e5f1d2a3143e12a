"""The vehicle agent: perception, spacing policy, upper and low-level controllers, CAN io, loop."""
