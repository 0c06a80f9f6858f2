"""Foundation: parameters, the wire contract, the bus interface, the receiver guard, faults."""
