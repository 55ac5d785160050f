"""The companion computer: estimator, eigenaxis controller, mission, and its MAVLink node.

Everything it knows about the vehicle comes from the airframe file and the link; it never imports
the plant.
"""
