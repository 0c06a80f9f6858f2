"""The Zenoh transport: the bus over Zenoh, its configuration and flags, the router, and the
certificates and access control of a secured deployment."""
