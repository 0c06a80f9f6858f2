"""One OS process per node: the process loops, the run description they share, how a process
ends (exit statuses, a log that fails), its CPU priority, the kernel cache, the scripted kills and
restarts the world announces, the watchdog that ends a stuck process, and `soundseek status`."""
