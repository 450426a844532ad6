"""The report's worker processes give the report of one process, row for row."""

import json

from lhd_smpc.tools import report


def _results(tmp_path, name, jobs):
    output = tmp_path / name
    report.main(['--duration', '14', '--runs', 'slip_aware_switching', 'pure_pursuit',
                 '--output', str(output), '--jobs', str(jobs)])
    return output, json.loads((output / 'metrics.json').read_text())['results']


def test_report_in_worker_processes_has_the_rows_and_figures_of_one_process(tmp_path):
    serial_dir, serial = _results(tmp_path, 'serial', 1)
    parallel_dir, parallel = _results(tmp_path, 'parallel', 2)
    assert list(parallel) == list(serial) == ['slip-aware switching MPC', 'pure pursuit']
    for label, row in serial.items():
        for key in ('rms_e_d_m', 'max_e_d_m', 'rms_e_h_rad', 'mode_switches'):
            assert parallel[label][key] == row[key], (label, key)
    for name in ('path.png', 'errors.png', 'inputs.png', 'metrics.md'):
        assert (parallel_dir / name).is_file()
    assert sorted(p.name for p in (parallel_dir / 'bags').iterdir()) == \
        sorted(p.name for p in (serial_dir / 'bags').iterdir())
    assert not (parallel_dir / 'parts').exists()


def test_a_worker_gets_a_domain_of_its_own_and_no_discovery():
    environ = {'ROS_DOMAIN_ID': '99', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    domains = [report.worker_environment(index, environ)['ROS_DOMAIN_ID'] for index in range(5)]
    assert domains == ['100', '1', '2', '3', '4']
    assert report.worker_environment(0, environ)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF'
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    assert report.worker_environment(0, environ)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF'
