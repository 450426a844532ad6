"""
The SlipEKF step of this tree against that of another source tree, on the same measurements.

``python -m lhd_smpc.tools.benchmarks.ekf_reference --reference DIR [--runs N]`` records the
measurements the ``ekf`` benchmark's 40 s circle feeds its filter at 5 Hz and 50 Hz
(:func:`lhd_smpc.tools.benchmarks.ekf.measurements`), then replays them through the default
``SlipEKF`` of the source tree ``DIR`` (a checkout of an older commit: ``lhd_smpc.ekf`` or
``lhd_smpc.estimation.ekf``) and of this tree in turn, ``N`` times each, each replay a process
of its own, and prints the thread CPU time per step, the medians and their ratio. With
``--filterpy`` the reference tree's plain filterpy EKF (``imm.PlainEkf``, the ``ekf``
benchmark's timing reference) is replayed in turn as well, and each tree's step is given as a
multiple of it. With ``--change-trigger X`` this tree's ``SlipEKF`` runs with
``EkfSettings(change_trigger=X)`` (the lazy bank of change hypotheses), the reference tree's with
its defaults. Alternating puts a slow phase of a shared machine on all of them alike.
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
if sys.argv[2] == 'filterpy':
    from lhd_smpc.tools.benchmarks.imm import PlainEkf
    factory = lambda: PlainEkf(period=float(sys.argv[3]))
else:
    try:
        from lhd_smpc.estimation.ekf import SlipEKF
    except ImportError:
        from lhd_smpc.ekf import SlipEKF
    factory = SlipEKF
    if sys.argv[2].startswith('slip:'):
        from lhd_smpc.estimation.settings import EkfSettings
        settings = EkfSettings(change_trigger=float(sys.argv[2][5:]))
        factory = lambda: SlipEKF(settings=settings)
calls = pickle.load(open(sys.argv[1], 'rb'))
best = float('inf')
for _ in range(3):
    ekf = factory()
    ekf.step(*calls[0])
    begin = time.thread_time()
    for call in calls[1:]:
        ekf.step(*call)
    best = min(best, (time.thread_time() - begin) / (len(calls) - 1))
print(best)
"""


def replay(tree, path, estimator='slip', period=0.2):
    """
    Return the CPU time per step of ``tree``'s estimator on the measurements at ``path`` [s].

    :param estimator: ``'slip'`` (its default ``SlipEKF``), ``'slip:X'`` (``SlipEKF`` with
        ``change_trigger`` X) or ``'filterpy'`` (``PlainEkf``)
    """
    environ = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE='OFF')
    result = subprocess.run([sys.executable, '-c', REPLAY, str(path), estimator, str(period)],
                            cwd=tree, env=environ, capture_output=True, text=True, timeout=600,
                            check=True)
    return float(result.stdout.split()[-1])


def main(argv=None):
    """Print the CPU time per step of both trees, alternately, their medians and the ratio."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.benchmarks.ekf_reference',
                                     description=__doc__.split('\n\n')[1])
    parser.add_argument('--reference', required=True, help='source tree of the reference')
    parser.add_argument('--runs', type=int, default=5, help='replays per tree (default 5)')
    parser.add_argument('--filterpy', action='store_true',
                        help="replay the reference tree's plain filterpy EKF in turn too")
    parser.add_argument('--change-trigger', type=float, default=0.0,
                        help="this tree's SlipEKF with this change_trigger (default 0: defaults)")
    options = parser.parse_args(argv)
    trees = {'reference': Path(options.reference).resolve(),
             'this tree': Path(__file__).resolve().parents[3]}
    # (name, tree, estimator) replayed in turn.
    lazy = f'slip:{options.change_trigger!r}' if options.change_trigger else 'slip'
    runs = [('reference', trees['reference'], 'slip'), ('this tree', trees['this tree'], lazy)]
    if options.filterpy:
        runs.append(('filterpy EKF', trees['reference'], 'filterpy'))
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    tuning = f'change_trigger {options.change_trigger:g} in this tree' if \
        options.change_trigger else 'defaults'
    print(f'SlipEKF.step ({tuning}) on the 40 s circle of the ekf benchmark, thread CPU time '
          f'per step (best of 3 replays in a process), {options.runs} processes per tree, '
          f'alternately; load average {load} at the start; target at 5 Hz: '
          f'{1e6 * STEP_TARGET:.0f} us.\n')
    header = '| measurement rate | reference [us] | this tree [us] | reference / this tree |'
    if options.filterpy:
        header += ' filterpy EKF [us] | reference / filterpy | this tree / filterpy |'
    print(header)
    print('|---' * header.count(' | ') + '|---|')
    with tempfile.TemporaryDirectory() as directory:
        for period in (0.2, 0.02):
            path = Path(directory) / f'{period}.pickle'
            path.write_bytes(pickle.dumps(measurements(period)))
            times = {name: [] for name, _, _ in runs}
            for _ in range(options.runs):
                for name, tree, estimator in runs:
                    times[name].append(replay(tree, path, estimator, period))
            median = {name: statistics.median(found) for name, found in times.items()}
            reference, this = median['reference'], median['this tree']
            row = (f'| {1.0 / period:.0f} Hz | {1e6 * reference:.0f} | {1e6 * this:.0f} | '
                   f'{reference / this:.2f} |')
            if options.filterpy:
                plain = median['filterpy EKF']
                row += f' {1e6 * plain:.0f} | {reference / plain:.2f} | {this / plain:.2f} |'
            print(row, flush=True)


if __name__ == '__main__':
    main()
