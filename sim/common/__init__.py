"""Plumbing every package uses: checked dataclasses and TOML, seed lists on the command line, output checks and atomic writes, workers tied to their parent, the job runner."""
