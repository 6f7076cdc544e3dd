"""The trials-to-target benchmark (issue 7): problems, methods, metrics and the task runner.

:mod:`benchmarks.trials_to_target` is the command line; this package does the work:

* :mod:`.problems` — the simulated cells, their required cycle times and ground truth;
* :mod:`.methods` — the optimisers compared, as a registry (one entry per method);
* :mod:`.runner` — one (problem, Td, method, seed) task, its cache file, the executors;
* :mod:`.metrics` — scoring against the ground truth, the summary and the Markdown table.
"""
