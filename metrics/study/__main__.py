"""`python -m metrics.study`."""

from metrics.study.run import main

if __name__ == "__main__":
    raise SystemExit(main())
