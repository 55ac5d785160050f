"""Shared ground of eigenquad: the command line, rotations, description files, the MAVLink link
and transport, scenarios, metrics and the in-process loop."""
