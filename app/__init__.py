"""The followme application: live pipeline, replay, recording, the synthetic world and the CLI.

The only package that imports both `tracker` and `flight`.
"""
