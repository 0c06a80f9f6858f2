"""Orchestration: one process group for `run --bus zenoh` (the launcher) and for `up` (the run
plan), the supervisor's view of the world, and the restart policy."""
