"""
The actuator identification's fit: its CPU time, and its estimates against another tree's.

:meth:`lhd_smpc.identification.ActuatorIdentifier.fit` on a full window (60 commands of 0.2 s,
an 8 s window) of ``joint_states`` at 5, 20 and 50 Hz from the ideal plant and the hydraulic one
(tau 0.3 s, d 0.1 s; rates with 1e-4 rad/s of noise), thread CPU time per fit, the median of
``ROUNDS`` rounds of ``FITS`` fits. With ``--reference DIR`` the ``lhd_smpc/identification.py``
of the source tree ``DIR`` (the module alone, on this tree's ``lhd_smpc.actuator``) is timed on
the same streams, alternating round by round with this tree's, and both fit ``RANDOM_FITS``
random windows (lag 0-2.5 s, dead time 0-0.45 s, 5-50 Hz, noise 0-0.01 rad/s, some samples on
an articulation bound): how many give a fit in one and not in the other, another dead time,
and the largest difference of the lags.

``python -m lhd_smpc.tools.benchmarks identification [--reference=DIR]`` (with ``=``: the runner
takes a bare word for a benchmark name)
"""

import argparse
import importlib.util
import math
import pathlib
import statistics
import time

from lhd_smpc import identification
from lhd_smpc.actuator import ActuatorParams
from lhd_smpc.vehicle import Simulator
import numpy as np

ROUNDS, FITS, RANDOM_FITS = 7, 50, 500
RATES = (1, 4, 10)  # joint_states per control period of 0.2 s: 5, 20, 50 Hz
PLANTS = (('ideal', (0.0, 0.0)), ('hydraulic', (0.3, 0.1)))


def stream(plant, pieces, seed=0, steps=60, noise=1e-4, amplitude=0.05, sine=0.0):
    """Return the commands and rates of a run: ``[('c', t, u) | ('s', t, rate, bound)]``."""
    rng = np.random.default_rng(seed)
    sim = Simulator(actuator=ActuatorParams(*plant))
    items = []
    for k in range(steps):
        u = float(np.clip(amplitude * rng.standard_normal() + sine * math.sin(0.3 * k),
                          -0.3, 0.3))
        items.append(('c', sim.time, u))
        for _ in range(pieces):
            rate = sim.advance(u, 0.2 / pieces)
            items.append(('s', sim.time, rate + noise * rng.standard_normal(),
                          bool(abs(sim.state[3]) > 0.7)))
    return items


def identifier_of(module, items):
    """Return ``module``'s ActuatorIdentifier given ``items``."""
    identifier = module.ActuatorIdentifier()
    for item in items:
        if item[0] == 'c':
            identifier.command(item[1], item[2])
        else:
            identifier.sample(item[1], item[2], item[3])
    return identifier


def fit_time(identifier):
    """Return the thread CPU time of one fit [s], over ``FITS`` fits."""
    start = time.thread_time()
    for _ in range(FITS):
        identifier.fit()
    return (time.thread_time() - start) / FITS


def random_stream(seed):
    """Return the stream of one random window (lag, dead time, rate, noise, excitation)."""
    rng = np.random.default_rng(seed)
    tau = float(rng.choice([0.0, rng.uniform(0.0, 0.1), rng.uniform(0.0, 2.5)]))
    delay = float(rng.uniform(0.0, 0.45))
    noise = float(rng.choice([0.0, 1e-4, 1e-3, 1e-2]))
    return stream((tau, delay), int(rng.choice([1, 2, 5, 10])), seed=seed,
                  steps=int(rng.integers(10, 80)), noise=noise,
                  amplitude=float(rng.choice([0.001, 0.02, 0.2])), sine=0.1)


def compare(reference, count=RANDOM_FITS):
    """Return the differences of the two identifications' estimates on ``count`` windows."""
    decisions = delays = above = 0
    largest = 0.0
    for seed in range(count):
        items = random_stream(seed)
        old = identifier_of(reference, items).fit()
        new = identifier_of(identification, items).fit()
        if (old is None) != (new is None):
            decisions += 1
        elif old is not None and old.delay != new.delay:
            delays += 1
        elif old is not None:
            difference = abs(old.time_constant - new.time_constant)
            largest = max(largest, difference)
            above += difference > 1e-6
    return decisions, delays, largest, above


def load_reference(tree):
    """Return the identification module of the source tree ``tree``."""
    path = pathlib.Path(tree) / 'lhd_smpc' / 'identification.py'
    spec = importlib.util.spec_from_file_location('reference_identification', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv=None):
    """Print the fit's CPU time per stream (and against ``--reference``) as a Markdown table."""
    parser = argparse.ArgumentParser(prog='identification')
    parser.add_argument('--reference', help='source tree whose identification to compare')
    options = parser.parse_args(argv)
    reference = load_reference(options.reference) if options.reference else None
    modules = [identification] + ([reference] if reference else [])
    print(f'One fit on a full window, thread CPU time, median of {ROUNDS} rounds of {FITS} '
          'fits' + (f'; reference: {options.reference}, alternating' if reference else '')
          + ':\n')
    print('| joint_states | plant | fit [ms] |' + (' reference [ms] | ratio |' if reference
                                                   else ''))
    print('|---|---|---|' + ('---|---|' if reference else ''))
    for pieces in RATES:
        for name, plant in PLANTS:
            items = stream(plant, pieces)
            identifiers = [identifier_of(module, items) for module in modules]
            times = [[] for _ in modules]
            for index in range(ROUNDS):
                order = range(len(modules)) if index % 2 == 0 else reversed(range(len(modules)))
                for which in order:
                    times[which].append(fit_time(identifiers[which]))
            medians = [1e3 * statistics.median(values) for values in times]
            row = f'| {5 * pieces} Hz | {name} | {medians[0]:.3f} |'
            if reference:
                row += f' {medians[1]:.3f} | {medians[1] / medians[0]:.2f}x |'
            print(row, flush=True)
    if reference:
        decisions, delays, largest, above = compare(reference)
        print(f'\n{RANDOM_FITS} random windows: {decisions} give a fit in one and not the '
              f'other, {delays} another dead time; the lags differ by at most {largest:.2g} s '
              f'({above} by more than 1e-6 s).')
