"""The SITL lander: truth dynamics, disturbances and scenarios (pure core, no I/O)."""
