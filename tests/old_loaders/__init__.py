"""The scenario, faults and plan loaders as they were before the files became msgspec Structs
(commit b936fc2), kept to compare today's loaders with (``tests/test_declared_files.py``)."""
