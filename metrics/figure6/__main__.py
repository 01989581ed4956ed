"""`python -m metrics.figure6`."""

from metrics.figure6.run import main

if __name__ == "__main__":
    raise SystemExit(main())
