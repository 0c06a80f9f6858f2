"""The two operating modes and the shared meaning of the fields of a mode-machine state array."""

LISTENING = 0.0
MOVEMENT = 1.0

TO_LISTENING = -1.0  #: value of the "just switched" field on a movement→listening tick
TO_MOVEMENT = 1.0  #: ... on a listening→movement tick
