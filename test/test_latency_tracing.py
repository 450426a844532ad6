"""The latency benchmark's traces: a node's time split into the hop and its compute."""

from lhd_smpc.tools.benchmarks.tracing import load, node_stages
import pytest

MS = 1_000_000  # [ns]


def test_a_node_is_timed_from_the_input_that_completed_its_set_to_its_output():
    # Stamp 1: joint_states (published at 1 ms) came at 2 ms, odom (published at 3 ms) at
    # 5 ms and completed the set; the output went out at 9 ms. Stamp 2: no output, left out.
    taken = [('joint_states', 1, 2 * MS), ('odom', 1, 5 * MS), ('odom', 2, 30 * MS),
             ('odom', 1, 12 * MS)]  # a repeat after the output: not what completed the set
    published = [('odometry/filtered', 1, 9 * MS), ('odometry/filtered', 1, 13 * MS)]
    sources = {('joint_states', 1): 1 * MS, ('odom', 1): 3 * MS, ('odom', 2): 29 * MS}
    stages = node_stages(('odom', 'joint_states'), 'odometry/filtered', taken, published,
                         [1, 2], sources)
    assert stages['hop'] == pytest.approx([2e-3])
    assert stages['compute'] == pytest.approx([4e-3])


def test_a_process_that_left_no_trace_has_no_records(tmp_path):
    assert load(str(tmp_path / 'missing.json')) == ([], [])
