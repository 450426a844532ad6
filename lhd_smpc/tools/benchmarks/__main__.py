"""
Run benchmarks: ``python -m lhd_smpc.tools.benchmarks [name ...] [--option ...]``.

All of ``NAMES`` without a name; options (``robustness --quick``) go to the named benchmarks.
"""

import sys

from lhd_smpc.tools.benchmarks import NAMES, run

if __name__ == '__main__':
    arguments = sys.argv[1:]
    names = [argument for argument in arguments if not argument.startswith('-')
             and not argument.isdigit()]
    options = [argument for argument in arguments if argument not in names]
    run(names or NAMES, options)
