"""What the benchmarks that sweep swarm sizes share: their command line and the line that says
what machine the figures come from. Run nothing; imported by ``bench_mission_load.py`` and
``bench_formation_step.py``."""

from __future__ import annotations

import argparse
import os
import platform


def sizes_parser(doc: str, default_sizes: list[int], default_repeats: int) -> argparse.ArgumentParser:
    """A parser with ``--sizes N ...`` and ``--repeats R``, described by ``doc``'s first paragraph."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=default_sizes,
                   help=f"swarm sizes (default {' '.join(map(str, default_sizes))})")
    p.add_argument("--repeats", type=int, default=default_repeats,
                   help=f"repeats per size; figures are their median (default {default_repeats})")
    return p


def machine() -> str:
    """Python's version and the cores of this machine, for the first line of a table."""
    return f"python {platform.python_version()}, {os.cpu_count()} cores"
