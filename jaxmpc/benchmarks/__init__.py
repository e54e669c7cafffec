"""Benchmarks behind ``jaxmpc bench``.

Each module exposes ``add_arguments(parser)`` (its command-line options, with
units) and ``run(args) -> dict`` (the figures it measured, JSON-serialisable;
the command line prints them and writes them with ``--json``). The scripts in
``experiments/`` are thin wrappers over these.
"""
