"""Reports of finished runs: tracking-error figures, 3-D animations, Monte Carlo reports."""
