"""The I/O that flies a vehicle: the fixed-rate setpoint sender and safe stop (sender), the MAVSDK and pymavlink
backends, connection URLs (endpoint), flight modes, the sender's phase lock and the gimbal channel.

The only modules outside flight/sim/ that import mavsdk or pymavlink. docs/flight_link.md tells the story.
"""
