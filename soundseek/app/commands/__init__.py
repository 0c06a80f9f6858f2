"""One module per ``soundseek`` subcommand, each with its parser (``add_parser``) and what it
runs (``run``); :mod:`soundseek.app.cli` is the dispatcher. ``inspect`` is
:mod:`soundseek.app.loginfo`."""
