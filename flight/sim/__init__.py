"""The simulated autopilot: a kinematic multicopter behind a MAVLink endpoint with PX4 and ArduPilot personalities.

Product code: the demo, the sim tests and a user's QGroundControl all talk to it.
"""
