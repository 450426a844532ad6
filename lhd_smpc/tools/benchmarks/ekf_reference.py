"""
The SlipEKF step of this tree against that of another source tree, on the same measurements.

``python -m lhd_smpc.tools.benchmarks.ekf_reference --reference DIR [--runs N]`` records the
measurements the ``ekf`` benchmark's 40 s circle feeds its filter at 5 Hz and 50 Hz
(:func:`lhd_smpc.tools.benchmarks.ekf.measurements`), then replays them through the default
``SlipEKF`` of the source tree ``DIR`` (a checkout of an older commit: ``lhd_smpc.ekf`` or
``lhd_smpc.estimation.ekf``) and of this tree in turn, ``N`` times each, each replay a process
of its own, and prints the thread CPU time per step, the medians and their ratio. Alternating
puts a slow phase of a shared machine on both trees alike.
"""

import argparse
import os
from pathlib import Path
import pickle
import statistics
import subprocess
import sys
import tempfile

from lhd_smpc.tools.benchmarks.ekf import measurements, STEP_TARGET

# Run in the tree under test: replay the pickled measurements, print the CPU time per step.
REPLAY = """
import pickle, sys, time
try:
    from lhd_smpc.estimation.ekf import SlipEKF
except ImportError:
    from lhd_smpc.ekf import SlipEKF
calls = pickle.load(open(sys.argv[1], 'rb'))
best = float('inf')
for _ in range(3):
    ekf = SlipEKF()
    ekf.step(*calls[0])
    begin = time.thread_time()
    for call in calls[1:]:
        ekf.step(*call)
    best = min(best, (time.thread_time() - begin) / (len(calls) - 1))
print(best)
"""


def replay(tree, path):
    """Return the CPU time per step of ``tree``'s SlipEKF on the measurements at ``path`` [s]."""
    environ = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE='OFF')
    result = subprocess.run([sys.executable, '-c', REPLAY, str(path)], cwd=tree, env=environ,
                            capture_output=True, text=True, timeout=600, check=True)
    return float(result.stdout.split()[-1])


def main(argv=None):
    """Print the CPU time per step of both trees, alternately, their medians and the ratio."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.benchmarks.ekf_reference',
                                     description=__doc__.split('\n\n')[1])
    parser.add_argument('--reference', required=True, help='source tree of the reference')
    parser.add_argument('--runs', type=int, default=5, help='replays per tree (default 5)')
    options = parser.parse_args(argv)
    trees = {'reference': Path(options.reference).resolve(),
             'this tree': Path(__file__).resolve().parents[3]}
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'SlipEKF.step (defaults) on the 40 s circle of the ekf benchmark, thread CPU time '
          f'per step (best of 3 replays in a process), {options.runs} processes per tree, '
          f'alternately; load average {load} at the start; target at 5 Hz: '
          f'{1e6 * STEP_TARGET:.0f} us.\n')
    print('| measurement rate | reference [us] | this tree [us] | reference / this tree |')
    print('|---|---|---|---|')
    with tempfile.TemporaryDirectory() as directory:
        for period in (0.2, 0.02):
            path = Path(directory) / f'{period}.pickle'
            path.write_bytes(pickle.dumps(measurements(period)))
            times = {name: [] for name in trees}
            for _ in range(options.runs):
                for name, tree in trees.items():
                    times[name].append(replay(tree, path))
            reference, this = (statistics.median(times[name]) for name in trees)
            print(f'| {1.0 / period:.0f} Hz | {1e6 * reference:.0f} | {1e6 * this:.0f} | '
                  f'{reference / this:.2f} |', flush=True)


if __name__ == '__main__':
    main()
