"""
The ROS lockstep loop of the paper scenario, this tree against another, run alternately.

``python -m lhd_smpc.tools.benchmarks.alternate --reference DIR [--runs N] [--duration S]`` runs
``bringup`` (the five nodes in one process, lockstep, ``config/paper_circle.yaml``) from the
source tree ``DIR`` (a checkout of an older commit, say ``git worktree add /tmp/f320d49
f320d49``) and from this tree in turn, ``N`` times each, every run a process group of its own
on a ROS_DOMAIN_ID of its own (discovery LOCALHOST), and prints the wall time of each run as
``bringup`` reports it, the medians and their ratio. Alternating puts a slow phase of a shared
machine on both trees alike.
"""

import argparse
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys

from lhd_smpc.tools.benchmarks.loop import check_isolation
from lhd_smpc.tools.processes import start_process, stop_process

DONE = re.compile(r'scenario done: t_sim = ([0-9.]+) s in ([0-9.]+) s wall')
TIMEOUT = 900.0


def bringup_wall(tree, domain, duration):
    """
    Run ``bringup`` from the source tree ``tree``; return ``(simulated, wall)`` [s].

    :raises RuntimeError: the run failed or printed no result
    """
    environ = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(tree),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    command = [sys.executable, '-m', 'lhd_smpc.nodes.bringup', '--duration', repr(duration),
               '--ros-args', '--params-file', str(Path(tree) / 'config' / 'paper_circle.yaml')]
    process = start_process(command, cwd=tree, env=environ, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = process.communicate(timeout=TIMEOUT)
    finally:
        stop_process(process)
    match = DONE.search(output or '')
    if process.returncode != 0 or match is None:
        raise RuntimeError(f'bringup in {tree} failed ({process.returncode}): {output[-500:]}')
    return float(match.group(1)), float(match.group(2))


def main(argv=None):
    """Print the wall times of the alternate runs, their medians and the ratio."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.benchmarks.alternate',
                                     description=__doc__.split('\n\n')[1])
    parser.add_argument('--reference', required=True, help='source tree of the reference')
    parser.add_argument('--runs', type=int, default=3, help='runs per tree (default 3)')
    parser.add_argument('--duration', type=float, default=400.0,
                        help='simulated seconds (default 400, the paper scenario)')
    options = parser.parse_args(argv)
    check_isolation()
    trees = {'reference': Path(options.reference).resolve(),
             'this tree': Path(__file__).resolve().parents[3]}
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    load = ', '.join(f'{value:.2f}' for value in os.getloadavg())
    print(f'bringup, paper_circle.yaml, {options.duration:.0f} s simulated, lockstep; '
          f'{options.runs} runs per tree, alternately; load average {load} at the start.\n')
    print('| run | tree | path | simulated [s] | wall [s] | real-time factor |')
    print('|---|---|---|---|---|---|')
    walls = {name: [] for name in trees}
    index = 0
    for run in range(options.runs):
        for name, tree in trees.items():
            index += 1
            simulated, wall = bringup_wall(tree, (base + index) % 100 + 1, options.duration)
            walls[name].append(wall)
            print(f'| {run + 1} | {name} | {tree} | {simulated:.1f} | {wall:.1f} | '
                  f'{simulated / wall:.1f}x |', flush=True)
    medians = {name: statistics.median(values) for name, values in walls.items()}
    print(f'\nmedian wall: reference {medians["reference"]:.1f} s, this tree '
          f'{medians["this tree"]:.1f} s; this tree is '
          f'{medians["reference"] / medians["this tree"]:.2f}x faster (target >= 2x).')


if __name__ == '__main__':
    main()
