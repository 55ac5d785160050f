"""Rotor geometry and allocation both ways, the motor model, and the airframe files both processes
read."""
