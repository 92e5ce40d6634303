"""Benchmarks run by ``snerl bench NAME``: one module each, defining ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Each prints its figures and, where a peer
(PyTorch, ...) is importable, the peer's figures measured in the same run and the ratio."""
