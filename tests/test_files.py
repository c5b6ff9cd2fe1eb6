"""mjnav.files: one writer per results directory, for every command that writes one."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from mjnav import cli
from mjnav.files import LOCK_FILE, DirectoryLock, DirectoryLocked, atomic_write_text, file_sha256

HOLD = textwrap.dedent("""
    import sys, time
    from mjnav.files import DirectoryLock
    with DirectoryLock(sys.argv[1], "holder"):
        print("locked", flush=True)
        time.sleep(120)
""")


@pytest.fixture
def held(tmp_path):
    """A results directory locked by another live process; yields (directory, process)."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "locked"
    yield out, proc
    proc.kill()
    proc.wait()


COMMANDS = {
    "eval": ["eval", "--agent", "random", "--task", "static_goal_static_spawn_static_map",
             "--maps", "127", "--episodes", "1", "--image-size", "16", "--episode-steps", "5"],
    "train": ["train", "--task", "static_goal_static_spawn_static_map", "--map", "127",
              "--steps", "10", "--image-size", "32", "--eval-episodes", "0"],
    "suite": ["suite", "--preset", "smoke"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_second_process_is_refused_with_the_holders_pid(held, command, capsys):
    out, proc = held
    assert cli.main(COMMANDS[command] + ["--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{out} is in use by pid {proc.pid} (holder, since " in err
    assert "wait for it to finish or stop it, or write to another directory" in err
    assert sorted(os.listdir(out)) == [LOCK_FILE]  # Nothing was written beside the lock.


def test_the_lock_of_a_killed_process_is_taken_over(held):
    out, proc = held
    with pytest.raises(DirectoryLocked):
        DirectoryLock(out, "second").__enter__()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with DirectoryLock(out, "second"):
        assert '"what": "second"' in (out / LOCK_FILE).read_text()
    with DirectoryLock(out, "third"):  # Released on exit, within one process too.
        pass


def test_atomic_write_and_hash(tmp_path):
    path = tmp_path / "deep" / "result.json"
    atomic_write_text(path, "{}\n")
    assert path.read_text() == "{}\n" and os.listdir(path.parent) == ["result.json"]
    assert file_sha256(path) == "ca3d163bab055381827226140568f3bef7eaac187cebd76878e0b63e9e442356"
