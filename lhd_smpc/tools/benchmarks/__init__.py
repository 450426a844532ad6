"""
Benchmarks that print numbers: ``python -m lhd_smpc.tools.benchmarks [name ...]``.

Each module here has a ``main()`` that runs one benchmark and prints a Markdown table.
Performance is measured here, never asserted by a timed test.
"""

import importlib
import inspect

NAMES = ('vehicle', 'projection', 'mpc', 'speed_change', 'drive', 'ekf', 'ekf_seeds',
         'ekf_limit', 'loop', 'latency', 'flood', 'glitch', 'robustness', 'identification')


def run(names=NAMES, options=()):
    """
    Run the named benchmarks in order, each printing its own table.

    :param options: command-line options (``--quick``, say) for the benchmarks that take them
        (a ``main(argv)``); given, every named benchmark must take them
    """
    for name in names:
        if name not in NAMES:
            raise ValueError(f'names: unknown benchmark {name!r}; expected some of {NAMES}')
    for name in names:
        module = importlib.import_module(f'{__name__}.{name}')
        print(f'## {name}\n')
        if not options:
            module.main()
        elif inspect.signature(module.main).parameters:
            module.main(list(options))
        elif set(options) & {'-h', '--help'}:
            print(inspect.getdoc(module))
        else:
            raise SystemExit(f'benchmarks: {name} takes no options, got {" ".join(options)}')
        print()
