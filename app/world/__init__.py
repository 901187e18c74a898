"""The synthetic world of the demo: the scene a simulated camera sees (scene) and its render process (process)."""
