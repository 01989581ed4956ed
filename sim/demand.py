"""`python -m sim.demand` (a thin command module: the code lives in `sim.scenario.demand`)."""

from sim.scenario.demand import main

if __name__ == "__main__":
    raise SystemExit(main())
