"""`python -m sim.scenario`."""

from sim.scenario.spec import main

if __name__ == "__main__":
    raise SystemExit(main())
