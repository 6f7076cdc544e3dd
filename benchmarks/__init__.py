"""quietframe's benchmarks (run from the repository root, e.g. ``python -m benchmarks.trials_to_target``)."""
