"""
The slip EKF on the paper's schedule over many seeds: how often a step settles within 2 s.

The ``ekf`` benchmark's "paper schedule, real time 50 Hz" case (:func:`circle_run` with the
Fig. 7 slip, 400 s, 20 % jitter) run on :data:`SEEDS` instead of four seeds, so that the share
of steps settled within 2 s, per step size, has a sample of 60 to 90 steps behind it rather
than 4 to 12. ``python -m lhd_smpc.tools.benchmarks ekf_seeds`` prints the table (a few minutes
on this machine).
"""

from lhd_smpc.tools.benchmarks.ekf import circle_run, metrics, PAPER_SCHEDULE
import numpy as np

SEEDS = tuple(range(1, 31))
LIMITS = (2.0, 3.0)  # settle limits counted [s]


def settle_by_size(seeds=SEEDS, measurement_period=0.02, jitter=0.2):
    """
    Run the paper schedule on each seed and sort its settle times by step size.

    :return: ``({step size [rad]: settle times [s] (seeds x steps of that size)}, rms_beta per
        seed, coverage per seed)``
    """
    sizes = np.round(np.abs(np.diff(PAPER_SCHEDULE[1])), 6)
    settle, rms, coverage = [], [], []
    for seed in seeds:
        found = metrics(circle_run(measurement_period=measurement_period, jitter=jitter,
                                   schedule=PAPER_SCHEDULE, duration=400.0, seed=seed))
        settle.append(found.settle)
        rms.append(found.rms_beta)
        coverage.append(found.coverage)
    settle = np.array(settle)
    return ({float(size): settle[:, sizes == size].ravel() for size in np.unique(sizes)},
            np.array(rms), np.array(coverage))


def main():
    """Print the settle shares per step size and the RMS and coverage over the seeds."""
    by_size, rms, coverage = settle_by_size()
    print(f'Paper schedule (Fig. 7), 50 Hz with 20 % jitter, 400 s, seeds {SEEDS[0]}-'
          f'{SEEDS[-1]}; settle = time after a step until |beta_hat - beta| <= 0.005 rad '
          'holds for 3 s.\n')
    limits = ' | '.join(f'settled within {limit:g} s' for limit in LIMITS)
    print(f'| step [rad] | steps | {limits} | mean settle [s] | worst settle [s] |')
    print('|---|---|' + '---|' * len(LIMITS) + '---|---|')
    every = np.concatenate(list(by_size.values()))
    for label, times in list(by_size.items()) + [('all', every)]:
        shares = ' | '.join(f'{int(np.sum(times <= limit))}/{times.size}' for limit in LIMITS)
        name = label if isinstance(label, str) else f'{label:.2f}'
        print(f'| {name} | {times.size} | {shares} | {np.mean(times):.2f} | '
              f'{np.max(times):.2f} |')
    print(f'\nRMS beta t >= 5 s: mean {np.mean(rms):.4f} rad, worst seed {np.max(rms):.4f}; '
          f'3 sigma coverage: worst seed {np.min(coverage):.3f}.')
