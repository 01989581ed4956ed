"""`python -m metrics.batch` (a thin command module: the code lives in `metrics.closed_loop.batch`)."""

from metrics.closed_loop.batch import main

if __name__ == "__main__":
    raise SystemExit(main())
