"""One `trifocal serve` per data directory (service.serve.DataDirLock): a held lock is
refused naming its holder, a dead holder's lock is taken, and a Redis that outlived
its server keeps the directory (unit tests; tests/svc/test_serve.py runs two real
instances)."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from service.serve import DataDirBusy, DataDirLock
from tests.svc.stack import ROOT


def test_a_held_directory_is_refused_naming_the_holder(tmp_path):
    held = DataDirLock(tmp_path).acquire(port=8123, host="127.0.0.1")
    try:
        with pytest.raises(DataDirBusy) as e:
            DataDirLock(tmp_path).acquire(port=9000)
        msg = str(e.value)
        assert str(tmp_path) in msg and f"pid {os.getpid()}" in msg and "port 8123" in msg
        assert e.value.owner["port"] == 8123
    finally:
        held.release()
    again = DataDirLock(tmp_path).acquire(port=9000)
    try:
        assert json.loads((tmp_path / "serve.lock").read_text()) == {
            "pid": os.getpid(), "port": 9000}
    finally:
        again.release()


def test_a_stale_lock_file_is_taken_over(tmp_path):
    # what a crashed instance leaves: the file, naming a process that no longer exists
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "serve.lock").write_text(json.dumps({"pid": dead.pid, "port": 8000,
                                                     "redis_pid": dead.pid}))
    lock = DataDirLock(tmp_path).acquire(port=8001)
    try:
        assert json.loads((tmp_path / "serve.lock").read_text())["port"] == 8001
    finally:
        lock.release()


_HOLDER = """
import subprocess, sys, time
from service.serve import DataDirLock
lock = DataDirLock(sys.argv[1]).acquire(port=7777)
child = None
if sys.argv[2] == "redis":
    child = subprocess.Popen(["sleep", "60"], pass_fds=(lock.fd,))
    lock.update(redis_pid=child.pid)
print(child.pid if child else 0, flush=True)
time.sleep(60)
"""


def _holder(tmp_path, mode):
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path), mode], cwd=ROOT,
                         stdout=subprocess.PIPE, text=True)
    child = int(p.stdout.readline())
    return p, child


def test_the_lock_of_a_killed_instance_is_released(tmp_path):
    p, _ = _holder(tmp_path, "alone")
    try:
        with pytest.raises(DataDirBusy, match=f"pid {p.pid}, port 7777"):
            DataDirLock(tmp_path).acquire(port=1)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    DataDirLock(tmp_path).acquire(port=2).release()


def test_a_redis_that_outlived_its_server_keeps_the_directory(tmp_path):
    p, redis_pid = _holder(tmp_path, "redis")
    p.send_signal(signal.SIGKILL)
    p.wait()
    try:
        with pytest.raises(DataDirBusy) as e:
            DataDirLock(tmp_path).acquire(port=1)
        assert f"its embedded Redis (pid {redis_pid}) still runs" in str(e.value)
    finally:
        os.kill(redis_pid, signal.SIGKILL)
    end = time.monotonic() + 5
    while True:  # the orphan is reaped by init; its fd closes as it exits
        try:
            DataDirLock(tmp_path).acquire(port=2).release()
            break
        except DataDirBusy:
            assert time.monotonic() < end
            time.sleep(0.05)


def test_an_unwritable_data_directory_is_a_message_not_a_traceback(tmp_path):
    if os.geteuid() == 0:
        target = "/proc/version/trifocal"  # not a directory, even for root
    else:
        target = str(tmp_path / "ro" / "x")
        (tmp_path / "ro").mkdir(mode=0o500)
    env = {k: v for k, v in os.environ.items()
           if k != "REDIS_URL" and not k.startswith("TRIFOCAL_")}
    r = subprocess.run([sys.executable, "-m", "service.serve", "--data-dir", target],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "cannot lock the data directory" in r.stderr, r
    assert target in r.stderr and "Traceback" not in r.stderr, r.stderr
