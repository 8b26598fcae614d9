"""One writer per run directory, and a lock file that never holds a password."""

import subprocess
import sys

import pytest

from wayfinder_jax.rundir import LOCK_FILE, lock_run_dir, redact_command


def test_redact_command_hides_every_url_password():
    cmd = ("wayfinder eval --url http://user:PW@host:8000/v1 --record r.jsonl "
           "--reference https://a:b%40c@h/x")
    assert redact_command(cmd) == ("wayfinder eval --url http://user:***@host:8000/v1 "
                                   "--record r.jsonl --reference https://a:***@h/x")
    assert redact_command("--url http://host:8000 --out a@b") == "--url http://host:8000 --out a@b"


def test_a_second_writer_is_refused_without_the_password(tmp_path):
    code = ("import sys, time; from pathlib import Path; "
            "from wayfinder_jax.rundir import lock_run_dir; "
            f"sys.argv = ['wayfinder', 'eval', '--url', 'http://me:s3cret@host:1']; "
            f"lock_run_dir(Path({str(tmp_path)!r})); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert "s3cret" not in (tmp_path / LOCK_FILE).read_text()
        with pytest.raises(ValueError, match=f"being written by pid {holder.pid}") as info:
            lock_run_dir(tmp_path)
        assert "s3cret" not in str(info.value) and "me:***@host" in str(info.value)
    finally:
        holder.kill()
        holder.wait()
    lock_run_dir(tmp_path)  # the kernel dropped the dead holder's lock
