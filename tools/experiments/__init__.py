"""The papers' experiments: the runner, the experiments and their reports, the plots."""
