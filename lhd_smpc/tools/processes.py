"""
Child processes in a process group of their own, ended with the whole group.

A node process may start threads or children of its own; signalling only the process leaves
them behind. :func:`start_process` starts a command as the leader of a new session (its own
process group), :func:`stop_process` sends SIGINT to the whole group (a ROS node shuts down
cleanly on it), waits a bounded time, then sends SIGKILL to the group. Benchmarks and tests
that start processes use these two, and end every process they started, also on failure.
"""

import os
import signal
import subprocess

GRACE = 5.0  # [s] between SIGINT and SIGKILL


def start_process(args, **kwargs):
    """Start ``args`` (``subprocess.Popen`` keywords) as the leader of a new process group."""
    return subprocess.Popen(args, start_new_session=True, **kwargs)


def _signal_group(process, signum):
    try:
        os.killpg(process.pid, signum)
    except ProcessLookupError:
        pass  # the whole group has exited already


def stop_process(process, grace=GRACE):
    """
    End the process group of ``process`` (from :func:`start_process`); return its exit code.

    SIGINT to the group, then SIGKILL to the group when the leader is still running after
    ``grace`` seconds; whatever is left of the group after the leader has exited gets SIGKILL
    too (on Linux a group's id is not reused while the group has members).

    A leader reaped before this call (``communicate()`` or ``poll()`` saw it exit) may have left
    no member, and then its pid, which was the group's id, can belong to a new, unrelated
    process group by now (pids wrap around: threads take them too). Its group is signalled only
    while no process has that pid, that is, while the id still names what is left of the
    original group.
    """
    if process.poll() is None:
        _signal_group(process, signal.SIGINT)
        try:
            process.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
        _signal_group(process, signal.SIGKILL)  # ours: the leader was alive a moment ago
    elif not os.path.exists(f'/proc/{process.pid}'):
        _signal_group(process, signal.SIGKILL)
    return process.wait()
