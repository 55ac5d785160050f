"""Shared ground of eigenquad, the bottom layer both processes stand on: quaternion algebra, TOML
checking, scenarios, the magnetic model, the MAVLink link layer and transport, the parameter,
command and stream-interval protocols, and the flight-log readers.  Nothing here imports the
mixer, either process or the command line (tests/test_layers.py reads the imports)."""
