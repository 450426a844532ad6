"""
The package's layout: a ROS-free core, the ROS side in ``nodes`` and ``tools``, small modules.

The core (every module of ``lhd_smpc`` outside ``lhd_smpc/nodes`` and ``lhd_smpc/tools``)
holds the mathematics and imports nothing of ROS, so it runs and is tested without a ROS
installation. The nodes convert messages and delegate; the tools (report, soak, benchmarks,
documentation generators) drive the nodes from the repository.
"""

from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'lhd_smpc'
ROS_SIDE = ('nodes', 'tools')
MAX_LINES = 700


def core_modules():
    """Return the dotted names of the core's modules."""
    names = []
    for path in sorted(PACKAGE.rglob('*.py')):
        parts = path.relative_to(ROOT).with_suffix('').parts
        if parts[1] in ROS_SIDE:
            continue
        names.append('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return names


def test_the_core_is_every_module_outside_nodes_and_tools():
    modules = core_modules()
    assert {'lhd_smpc.mpc', 'lhd_smpc.estimation.ekf', 'lhd_smpc.path.curve',
            'lhd_smpc.scenario'} <= set(modules)
    assert 'lhd_smpc' in modules
    assert not [name for name in modules if set(name.split('.')[1:2]) & set(ROS_SIDE)]


def test_the_core_imports_no_ros():
    # A fresh interpreter: this one has rclpy loaded already.
    code = ('import importlib, sys\n'
            'for name in sys.argv[1:]:\n'
            '    importlib.import_module(name)\n'
            'print(" ".join(sorted(m for m in sys.modules if m.split(".")[0] == "rclpy"\n'
            '                      or m.split(".")[0].endswith(("_msgs", "_interfaces")))))\n')
    result = subprocess.run([sys.executable, '-c', code, *core_modules()], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [], f'the core imports ROS: {result.stdout}'


@pytest.mark.parametrize('name', core_modules())
def test_a_core_module_stays_small(name):
    path = ROOT / Path(*name.split('.'))
    path = path / '__init__.py' if path.is_dir() else path.with_suffix('.py')
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f'{name}: {lines} lines (split it by job)'


def test_a_tool_that_starts_processes_finds_the_repository_root():
    from lhd_smpc.tools.benchmarks import flood
    assert flood.PACKAGE_ROOT == ROOT
