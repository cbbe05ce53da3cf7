"""Benchmarks of the report's figures: experiment -> harness -> rows -> CSV -> figures, tables,
REPORT.md.

``experiment``  the declarative definitions under ``experiments/*.toml`` and their sweeps
``workloads``   how each stage is timed from the library, and the variants by name
``harness``     warm-ups, repetitions, statistics; runs a sweep with resume and shards
``results``     the CSV schema: one tidy row per measurement
``plots``       one figure per experiment
``verdicts``    the explicit rules that decide whether a claim of the report holds
``report``      tables and REPORT.md
"""
