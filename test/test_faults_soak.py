"""
Faults: the soak (``python -m lhd_smpc.tools.soak``), short: a minute of the lockstep loop.

The full hour runs as a separate command (README); here the same code runs 60 simulated
seconds through the five real nodes and must pass: no failure, the tracking bound held, memory
flat. Wall times (the real-time factor, the longest gap between two states) depend on the
machine and are printed, not asserted. The slip schedule of the soak and the refusal to run
without local-only discovery are checked too.
"""

from lhd_smpc.nodes.kinematic_sim import SPECS
from lhd_smpc.tools import soak
import pytest

RESEND_PERIOD = next(spec.default for spec in SPECS if spec.name == 'resend_period')


def test_slip_schedule_repeats_the_paper_steps_to_the_end():
    times, beta = soak.slip_schedule(3600.0)
    assert len(times) == len(beta) == 72
    assert times[0] == 0.0 and times[-1] == 3550.0
    assert all(b - a == 50.0 for a, b in zip(times, times[1:]))
    assert tuple(beta[:8]) == soak.PAPER_SLIP and tuple(beta[64:]) == soak.PAPER_SLIP
    times, beta = soak.slip_schedule(60.0)
    assert times == [0.0, 50.0] and beta == [0.01, 0.03]
    with pytest.raises(ValueError, match='hours'):
        soak.run_soak(hours=0.0)


def test_one_minute_soak_passes():
    lines = []
    result = soak.run_soak(hours=60.0 / 3600.0, progress_period=30.0, report=lines.append)
    print(result.summary())
    assert result.passed, result.failures
    assert result.sim_time >= 60.0 - 1e-6
    assert result.states >= 300 and result.commands >= result.states - 1
    assert 0.0 < result.max_abs_e_d < result.bound == 0.2
    assert 0.0 < result.max_abs_command <= 0.5 and result.max_abs_gamma < 0.785
    assert result.rss_growth_mb < 20.0
    # No state re-published unanswered: in one process nothing is lost, so the simulator
    # re-publishes a state (after resend_period of wall time without its command) only when the
    # machine stalled the loop that long. The longest wall time between two states is the
    # machine's figure (in result.summary(), printed), not asserted.
    assert result.resent == 0 or result.max_gap_s >= RESEND_PERIOD, result.summary()
    assert 'ERROR' not in result.worst_levels.values()
    assert lines[0].startswith('soak: 60 s simulated') and 'RSS' in lines[-1]


def test_soak_command_exits_1_on_fail(capsys):
    # An impossible memory limit: the run itself is fine, the verdict must be FAIL.
    code = soak.main(['--hours', str(10.0 / 3600.0), '--progress', '5', '--max-growth', '-1'])
    output = capsys.readouterr().out
    assert code == 1
    assert 'failure: RSS grew' in output and output.rstrip().endswith('FAIL')


def test_soak_command_refuses_without_local_discovery(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    with pytest.raises(SystemExit, match='ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST'):
        soak.main(['--hours', '0.01'])
