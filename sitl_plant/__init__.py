"""The simulated quadrotor: rigid body and rotors, ESC/motor models, sensors, and the MAVLink
plant process."""
