"""The pure follow core: a function of (state, inputs, config, dt) returning (new state, command).

No I/O, clock, threads, asyncio, mavsdk or pymavlink here (tests/test_architecture.py keeps it so): the PID,
the follow / orbit / lead controller, the safety envelope, the gimbal's aim, the vehicle history, the value
types and the error tree. docs/controller.md tells the story.
"""
