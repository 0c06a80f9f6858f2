"""The application: the command line, the paper's tables, robustness sweeps, plots."""
