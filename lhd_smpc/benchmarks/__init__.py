"""
Benchmarks that print numbers: ``python -m lhd_smpc.benchmarks [name ...]``.

Each module here has a ``main()`` that runs one benchmark and prints a Markdown table.
Performance is measured here, never asserted by a timed test.
"""

import importlib

NAMES = ('vehicle', 'projection', 'mpc', 'speed_change', 'drive', 'ekf', 'ekf_seeds',
         'ekf_limit', 'loop', 'latency', 'flood', 'glitch')


def run(names=NAMES):
    """Run the named benchmarks in order, each printing its own table."""
    for name in names:
        if name not in NAMES:
            raise ValueError(f'names: unknown benchmark {name!r}; expected some of {NAMES}')
        module = importlib.import_module(f'{__name__}.{name}')
        print(f'## {name}\n')
        module.main()
        print()
