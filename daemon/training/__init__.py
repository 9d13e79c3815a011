"""Training in simulation, for the CLI and bench/ alike: seeds of the learner (`train`), the
parameter search (`sweep`), the worker pool (`pool`) and the live progress lines (`progress`)."""
