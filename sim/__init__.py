"""The simulated rig: blast scene, event-camera model, pulse controller on a pty.

A product feature: operators dry-run a station file against it before a shot.
"""
