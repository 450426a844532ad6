"""The README documents every parameter of every node, with the default the code declares."""

from pathlib import Path
import re

from lhd_smpc.nodes import (bringup, kinematic_sim, path_planner, slip_estimator, switching_mpc,
                            tracking_error)
import pytest

README = Path(__file__).resolve().parents[1] / 'README.md'
SPECS = {
    'path_planner': path_planner.PARAMETERS,
    'tracking_error': tracking_error.PARAMETERS,
    'slip_estimator': slip_estimator.FILTER_PARAMETERS + slip_estimator.NODE_PARAMETERS,
    'switching_mpc': switching_mpc.PARAMETERS,
    'kinematic_sim': kinematic_sim.SPECS,
    'bringup': bringup.SPECS,
}
ROW = re.compile(r'^\| `([^`]+)` \| `([^`]*)` \|')


def documented(node):
    """Return ``{name: default text}`` of the table after ``<!-- parameters: node -->``."""
    lines = README.read_text().splitlines()
    marker = f'<!-- parameters: {node} -->'
    assert marker in lines, f'README.md has no {marker}'
    rows = {}
    for line in lines[lines.index(marker) + 1:]:
        if not line.startswith('|'):
            if rows:
                break
            continue
        match = ROW.match(line)
        if match:
            rows[match.group(1)] = match.group(2)
    return rows


@pytest.mark.parametrize('node', sorted(SPECS))
def test_every_parameter_is_documented_with_its_default(node):
    rows = documented(node)
    declared = {spec.name: repr(spec.default) for spec in SPECS[node]}
    missing = sorted(set(declared) - set(rows))
    stale = sorted(set(rows) - set(declared))
    assert not missing, f'{node}: parameters not in the README: {missing}'
    assert not stale, f'{node}: README rows for parameters the node does not have: {stale}'
    wrong = {name: (rows[name], default) for name, default in declared.items()
             if rows[name] != default}
    assert not wrong, f'{node}: README default differs from the code (README, code): {wrong}'
