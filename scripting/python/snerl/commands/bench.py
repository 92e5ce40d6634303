"""``snerl bench NAME``: run one benchmark from :mod:`snerl.benchmarks`."""

from __future__ import annotations

import importlib
import pkgutil

from snerl import benchmarks

NAME = "bench"
HELP = "run a benchmark (figures and ratios against the named peer, measured in the same run)"


def _benchmarks():
    for info in sorted(pkgutil.iter_modules(benchmarks.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{benchmarks.__name__}.{info.name}")


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    for module in _benchmarks():
        b = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(b)
        b.set_defaults(_bench=module.run)


def run(args) -> int:
    return int(args._bench(args) or 0)
