"""`python -m predictor.baselines.social_lstm`: the training CLI (`cli.main`)."""

import sys

from predictor.baselines.social_lstm.cli import main

if __name__ == "__main__":
    sys.exit(main())
