"""The test environment: DDS on loopback, one domain per xdist worker, process groups ended."""

import os
import signal
import subprocess
import sys
import time

from conftest import MAX_DOMAIN_ID, worker_domain_id
from lhd_smpc.tools.processes import start_process, stop_process
import pytest


def test_each_xdist_worker_gets_a_domain_of_its_own():
    for session in (1, 57, 100):
        domains = [worker_domain_id(session, f'gw{k}') for k in range(16)]
        assert domains[0] == session
        assert len(set(domains)) == 16
        assert all(1 <= domain <= MAX_DOMAIN_ID for domain in domains)
    assert worker_domain_id(MAX_DOMAIN_ID, 'gw1') == 1
    assert worker_domain_id('42', None) == worker_domain_id(42, '') == 42
    assert worker_domain_id(42, 'master') == 42


def test_this_process_discovers_on_loopback_on_its_workers_domain():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in os.environ
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= MAX_DOMAIN_ID


def _gone(pid):
    """Return whether ``pid`` has exited (no process, or a zombie nobody reaped yet)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stat:
            return stat.read().rsplit(')', 1)[1].split()[0] == 'Z'
    except FileNotFoundError:
        return True


_PARENT = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
print(child.pid, flush=True)
time.sleep(60)
"""


def test_stopping_a_process_ends_its_whole_group():
    process = start_process([sys.executable, '-c', _PARENT], stdout=subprocess.PIPE, text=True)
    try:
        child = int(process.stdout.readline())
        assert os.getpgid(child) == process.pid != os.getpgid(0)
    finally:
        code = stop_process(process)
        process.stdout.close()
    assert code == -signal.SIGINT  # the KeyboardInterrupt out of the sleep
    deadline = time.monotonic() + 10.0
    while not _gone(child):
        assert time.monotonic() < deadline, 'the child outlived its group'
        time.sleep(0.01)


def test_a_process_that_ignores_sigint_is_killed_after_the_grace_period():
    code = ('import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
            'print("ready", flush=True); time.sleep(60)')
    process = start_process([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == 'ready'
    finally:
        code = stop_process(process, grace=0.5)
        process.stdout.close()
    assert code == -signal.SIGKILL


def test_stopping_a_process_reaped_long_ago_leaves_the_group_that_now_has_its_id_alone():
    # pids wrap around (threads take them too): by the time a leader reaped long ago is
    # stopped, its pid, once its group's id, can be a new session's. Stand-in: the Popen of an
    # exited, reaped process, pointed at another live session leader.
    old = start_process([sys.executable, '-c', 'pass'])
    old.wait()
    other = start_process([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        old.pid = other.pid
        stop_process(old)
        # An absence: a SIGKILL would end it at once, so half a second tells.
        with pytest.raises(subprocess.TimeoutExpired):
            other.wait(timeout=0.5)
    finally:
        stop_process(other)
