"""``python -m soundseek``: the command line."""

from soundseek.app.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
