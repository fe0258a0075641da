"""Validation tools: benchmarks, numerical checks, the Monte Carlo reference's generator, the
simulated robot and the lab-file writers they share with the tests. Run each as a module from the
repository root, e.g. ``python -m validation.bench_solve``; results go to ``validation/results/``
(:mod:`validation.common`)."""
