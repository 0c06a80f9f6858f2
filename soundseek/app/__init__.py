"""The application: the command line (``cli``, one module per subcommand in ``commands``), the
paper's tables, robustness sweeps, plots."""
