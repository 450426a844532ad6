"""Figures of the report, after the paper's Figs. 5-7, drawn with matplotlib's Agg backend."""

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

STYLES = ('-', '--', '-.', ':')


def _style(index):
    return {'linestyle': STYLES[index % len(STYLES)], 'linewidth': 1.2}


def _label_rows(axes, ylabels, title):
    """Label and grid the stacked rows ``axes``, the time axis at the bottom, the title on top."""
    for row, ylabel in zip(axes, ylabels):
        row.set_ylabel(ylabel, fontsize=8)
        row.grid(True, alpha=0.3)
    axes[0].legend(loc='upper right', fontsize=7)
    axes[-1].set_xlabel('time [s]')
    axes[0].set_title(title)


def _save(figure, filename):
    figure.tight_layout()
    figure.savefig(filename, dpi=110)
    plt.close(figure)


def plot_paths(path_xy, traces, filename, title):
    """Fig. 5: the reference path and every run's front axle in the plane."""
    figure, axes = plt.subplots(figsize=(7, 7))
    axes.plot(path_xy[:, 0], path_xy[:, 1], color='black', linewidth=2.5, alpha=0.3,
              label='reference path')
    for index, (label, trace) in enumerate(traces.items()):
        axes.plot(trace.x, trace.y, label=label, **_style(index))
    axes.set_xlabel('X [m]')
    axes.set_ylabel('Y [m]')
    axes.set_aspect('equal', adjustable='datalim')
    axes.grid(True, alpha=0.3)
    axes.legend(loc='best', fontsize=8)
    axes.set_title(title)
    _save(figure, filename)


def plot_errors(traces, filename, title):
    """Fig. 6: displacement, heading and curvature errors over time."""
    figure, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    names = (('e_d', 'displacement error e_d [m]'), ('e_h', 'heading error e_h [rad]'),
             ('e_c', 'curvature error e_c [1/m]'))
    for row, (key, _) in zip(axes, names):
        for index, (label, trace) in enumerate(traces.items()):
            row.plot(trace.t, getattr(trace, key), label=label, **_style(index))
    _label_rows(axes, [ylabel for _, ylabel in names], title)
    _save(figure, filename)


def plot_inputs(traces, filename, title):
    """Fig. 7: articulation angle and rate, switching mode, true and estimated slip."""
    figure, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for index, (label, trace) in enumerate(traces.items()):
        style = _style(index)
        axes[0].plot(trace.t, trace.gamma, label=label, **style)
        axes[1].plot(trace.t, trace.u, label=label, **style)
        axes[2].step(trace.t, trace.mode, where='post', label=label, **style)
        axes[3].plot(trace.t, trace.beta_hat, label=f'{label}: beta_hat', **style)
    first = next(iter(traces.values()))
    axes[3].plot(first.t, first.beta, color='black', linewidth=2.0, alpha=0.5,
                 label='true beta')
    _label_rows(axes, ('articulation gamma [rad]', 'rate u [rad/s]', 'switching mode',
                       'slip beta [rad]'), title)
    axes[3].legend(loc='upper right', fontsize=6)
    _save(figure, filename)
