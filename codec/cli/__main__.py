"""``python -m codec.cli ...`` is ``sadm ...`` (the tests and the docs run the command line so)."""

from codec.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main())
