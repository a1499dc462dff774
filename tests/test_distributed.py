"""One sweep run by 2 processes through ``jax.distributed`` (CPU, loopback) gives every sample
the same result as one process, and only process 0 writes files."""

import csv
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxcool import sweep as S
from jaxcool.cli import main

ROOT = Path(__file__).resolve().parents[1]
# A short PID sweep: the PID reads the noisy measurements, so every metric depends on the
# sample's drawn values and noise key; a process that ran another process's samples (or the
# wrong slice of them) gives other numbers.
CONFIG = 'controller = "pid"\nduration = 2.0\nn = 6\nseed = 3\n'
# --no-bound: the open-valve twin goes through the same sharded runner (one more compile in
# each of the three processes); the runner's split across processes is what is tested here.
SWEEP = [sys.executable, "-m", "jaxcool.cli", "sweep", "--no-plots", "--no-progress",
         "--no-bound"]  # fmt: skip


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(out):
    with open(out / "samples.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_two_processes_give_the_one_process_results(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(CONFIG)
    # One CPU device per process: the two processes' devices form the 2-device mesh.
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS="--xla_force_host_platform_device_count=1")  # fmt: skip
    port = _free_port()
    cmds = {"one": [*SWEEP, "--config", str(cfg), "--out", str(tmp_path / "one")]}
    for i in range(2):
        cmds[f"p{i}"] = [*SWEEP, "--config", str(cfg), "--out", str(tmp_path / f"p{i}"),
                         "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                         "--process-id", str(i)]  # fmt: skip
    procs = {k: subprocess.Popen(c, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True)
             for k, c in cmds.items()}  # fmt: skip
    logs = {}
    try:
        for k, p in procs.items():
            logs[k] = p.communicate(timeout=400)[0]
    finally:
        for p in procs.values():  # a process left waiting for a failed peer
            if p.poll() is None:
                p.kill()
                p.wait()
    for k, p in procs.items():
        assert p.returncode == 0, f"{k}:\n{logs.get(k, '(killed)')[-3000:]}"
    assert "process 1 of 2 done" in logs["p1"]
    assert not (tmp_path / "p1").exists()  # only process 0 writes

    one, two = (json.loads((tmp_path / d / "summary.json").read_text())["info"]
                for d in ("one", "p0"))  # fmt: skip
    assert (one["devices"], one["processes"]) == (1, 1)
    assert (two["devices"], two["processes"], two["chunk"]) == (2, 2, 6)  # 3 samples each

    ref, got = _rows(tmp_path / "one"), _rows(tmp_path / "p0")
    assert [r["index"] for r in got] == [str(i) for i in range(6)]
    assert len(got) == len(ref) and list(got[0]) == list(ref[0])
    for col in ref[0]:
        a, b = [r[col] for r in ref], [r[col] for r in got]
        if a[0] in ("true", "false"):
            assert a == b, col
        else:
            np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), rtol=1e-12,
                                       atol=1e-12, err_msg=col)  # fmt: skip
    e1, e2 = (np.load(tmp_path / d / "envelope.npz") for d in ("one", "p0"))
    np.testing.assert_array_equal(e2["index"], e1["index"])
    np.testing.assert_allclose(e2["T_e_K"], e1["T_e_K"], rtol=1e-12)


@pytest.mark.parametrize("argv, msg", [
    (["--coordinator", "127.0.0.1:1"], "go together"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "0",
      "--devices", "1"], "--devices"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"],
     "process_id"),
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
])  # fmt: skip
def test_bad_process_flags_are_rejected_before_jax_starts(argv, msg, tmp_path, monkeypatch,
                                                          capsys):  # fmt: skip
    # A device count in XLA_FLAGS: the sweep leaves this test process's flags alone.
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    assert main(["sweep", "--n", "2", "--out", str(tmp_path / "o"), *argv]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match="num_processes"):
        S.join_processes("127.0.0.1:1", 0, 0)
