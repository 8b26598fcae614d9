"""One writer per run directory, and a lock file that never holds a password."""

import subprocess
import sys

import pytest

from wayfinder_jax.base.rundir import LOCK_FILE, lock_run_dir, redact_command


def test_redact_command_hides_every_url_password():
    cmd = ("wayfinder eval --url http://user:PW@host:8000/v1 --record r.jsonl "
           "--reference https://a:b%40c@h/x")
    assert redact_command(cmd) == ("wayfinder eval --url http://user:***@host:8000/v1 "
                                   "--record r.jsonl --reference https://a:***@h/x")
    assert redact_command("--url http://host:8000 --out a@b") == "--url http://host:8000 --out a@b"


def test_a_second_writer_is_refused_without_the_password(tmp_path):
    code = ("import sys, time; from pathlib import Path; "
            "from wayfinder_jax.base.rundir import lock_run_dir; "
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


def test_eval_refuses_a_training_run_directory(tmp_path):
    """A training run killed before its first checkpoint holds only metrics.jsonl: eval
    neither writes its config.json there nor takes it as its own."""
    from wayfinder_jax.closedloop.eval_dir import RunLog

    (tmp_path / "metrics.jsonl").write_text("")
    with pytest.raises(ValueError, match=f"{tmp_path} holds a training run's files "
                                         r"\(metrics.jsonl\); an eval run never writes"):
        RunLog(tmp_path, {"split": "test"})
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]


def test_each_kind_refuses_the_other_and_takes_its_own(tmp_path):
    from wayfinder_jax.base.rundir import refuse_other_run

    (tmp_path / "summary.json").write_text("{}")
    refuse_other_run(tmp_path, "eval")
    with pytest.raises(ValueError, match=r"holds an eval run's files \(summary.json\); a "
                                         r"training run never writes into it"):
        refuse_other_run(tmp_path, "training")
    with pytest.raises(ValueError, match="unknown run kind"):
        refuse_other_run(tmp_path, "demo")


def test_the_training_kind_files_are_the_checkpoint_names():
    """`rundir` sits below `agent`, so it names the files only a training run writes itself:
    they are `agent.checkpoint`'s, every run file but the config (both kinds write one) and
    the curve (drawn from the metrics)."""
    from wayfinder_jax.agent import checkpoint
    from wayfinder_jax.base.rundir import KIND_FILES

    assert set(KIND_FILES["training"]) == set(checkpoint.RUN_FILES) - {
        checkpoint.CONFIG_FILE, checkpoint.CURVE_FILE}
