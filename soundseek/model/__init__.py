"""The model: the paper's acoustics, dynamics, estimation, control, formation and exploration."""
