"""Experiments: library functions returning result objects, each with a ``main()`` CLI.

Modules are imported explicitly (``from evaluation.experiments.localization_ate import
run_localization_ate``); importing this package loads none of them.
"""
