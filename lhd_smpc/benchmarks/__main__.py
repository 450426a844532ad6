"""Run benchmarks: ``python -m lhd_smpc.benchmarks [name ...]`` (all of ``NAMES`` without)."""

import sys

from lhd_smpc.benchmarks import NAMES, run

if __name__ == '__main__':
    run(sys.argv[1:] or NAMES)
