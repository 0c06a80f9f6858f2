"""The engines that run a scenario: in memory (every node in one process), the batch engine, a
replay of a run's messages, and the pool a sweep's runs execute in."""
