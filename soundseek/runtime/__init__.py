"""Running: the in-memory and batch engines, Zenoh process loops, the bus and launcher."""
