"""Several processes as one JAX program: `train_critic` in two processes on
127.0.0.1 (`--coordinator --num-processes --process-id`; JAX's CPU collectives, gloo), each with one
CPU device, against one process. Each process is a subprocess: jax.distributed starts before any
JAX computation, once per process."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import readjax.critic
from experiments import train_critic
from readjax import sharding
from readjax.critic.dataset import Dataset
from readjax.critic.config import TrainCriticConfig
from readjax.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
TASK = "overcooked/cramped_room"
# Two chunks of 10 steps, a checkpoint after each (--checkpoint-seconds 0): a save is collective,
# and on a wall-clock interval each process would decide it on its own clock.
FLAGS = ["--task", TASK, "--episodes", "24", "--steps", "20", "--chunk", "10", "--checkpoint-seconds", "0",
         "--batch", "64", "--hidden", "32", "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "6", "--agreement-rollouts", "2", "--progress", "false",
         "--wandb-mode", "disabled"]
# Each process prints what its train_critic.main returned (the metrics it computed).
DRIVER = ("import json, sys; from experiments import train_critic; "
          "print('METRICS ' + json.dumps(train_critic.main(sys.argv[1:])))")


def test_one_process_starts_no_distributed_system():
    assert not sharding.requested(environ={})
    assert not sharding.requested(num_processes=1, environ={"JAX_COORDINATOR_ADDRESS": ""})
    assert sharding.requested("127.0.0.1:1234", 2, 0, environ={})
    assert sharding.requested(environ={"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234"})
    assert sharding.requested(environ={"SLURM_STEP_NUM_TASKS": "4"})      # srun: JAX's cluster detection
    assert sharding.requested(environ={"OMPI_COMM_WORLD_SIZE": "2"})      # mpirun
    assert not sharding.requested(environ={"SLURM_STEP_NUM_TASKS": "1", "OMPI_COMM_WORLD_SIZE": "1"})
    assert sharding.initialize(environ={}) == 1 and not jax.distributed.is_initialized()
    assert sharding.is_main() and sharding.mesh() is None
    with pytest.raises(UserError, match=r"--process-id 2 must be below --num-processes 2"):
        TrainCriticConfig(task=TASK, out="o", num_processes=2, process_id=2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _metrics(log: str) -> dict:
    lines = [line for line in log.splitlines() if line.startswith("METRICS ")]
    assert lines, log[-3000:]
    return json.loads(lines[-1][len("METRICS "):])


def _files(d: Path) -> set[str]:
    """A critic folder's files, without the checkpoints' and params' content-hashed names."""
    return {str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and "d" not in p.relative_to(d).parts}


def _results(metrics: dict) -> dict:
    """The metrics without their timings (each process measures its own)."""
    from readjax.critic.training_run import TIMINGS
    return {k: v for k, v in metrics.items() if k not in TIMINGS}


def _diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


@pytest.mark.slow       # two subprocess trainings
def test_two_processes_train_the_critic_of_one_process(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu", WANDB_MODE="disabled", PYTHONPATH=str(ROOT))
    for k in ("XLA_FLAGS", "READJAX_DEVICES", "JAX_COORDINATOR_ADDRESS"):
        env.pop(k, None)
    two, devices2 = tmp_path / "two", tmp_path / "devices2"
    port = _free_port()
    logs = [tmp_path / f"process{i}.log" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", DRIVER, *FLAGS, "--out", str(two), "--coordinator",
                               f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
                              stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=ROOT)
             for i, log in enumerate(logs)]
    # Meanwhile one process with two (simulated) CPU devices: the same program on one host.
    p = subprocess.run([sys.executable, "-c", DRIVER, *FLAGS, "--out", str(devices2)], capture_output=True, text=True,
                       env=dict(env, XLA_FLAGS="--xla_force_host_platform_device_count=2"), cwd=ROOT, timeout=900)
    try:
        codes = [proc.wait(timeout=900) for proc in procs]
    finally:
        for proc in procs:
            proc.kill()
    text = [log.read_text() for log in logs]
    assert codes == [0, 0] and p.returncode == 0, "\n".join(t[-3000:] for t in text) + p.stdout[-2000:] + p.stderr[-2000:]
    m0, m1, m2 = _metrics(text[0]), _metrics(text[1]), _metrics(p.stdout)

    # The same data: each process collected 12 of the 24 episodes, gathered into every process.
    d_two, d_dev = Dataset.load(two / "dataset.npz"), Dataset.load(devices2 / "dataset.npz")
    for f in ("features", "actions", "reward", "done", "ret", "episode"):
        np.testing.assert_array_equal(getattr(d_two, f), getattr(d_dev, f))
    assert d_two.meta == d_dev.meta
    # Every process ends with the same critic (its own metrics from its own copy), and it is the
    # one-process two-device critic bit for bit: the same SPMD program, and the all-reduce of two
    # halves of a batch's gradient is one addition, the same in any order.
    assert _results(m0) == _results(m1) and m0 == json.loads((two / "metrics.json").read_text())
    assert m0["processes"] == 2 and m0["devices"] == 2 and "processes" not in m2
    c_two, c_dev = readjax.critic.load(two), readjax.critic.load(devices2)
    assert _diff(c_two.params, c_dev.params) == 0.0
    assert {k: m0[k] for k in ("r2", "mse", "final_loss", "sign_agreement", "mc_advantage_abs_mean")} == \
        {k: m2[k] for k in ("r2", "mse", "final_loss", "sign_agreement", "mc_advantage_abs_mean")}
    # Only process 0 wrote: the files are those of the one-process run, plus orbax's own record of
    # process 1's (empty) share of each multi-host training checkpoint.
    extra = _files(two) - _files(devices2)
    assert _files(devices2) <= _files(two) and extra and all(f.startswith("checkpoints/") and "process_1" in f
                                                              for f in extra), extra
    assert f"wrote {two}/" in text[0] and f"wrote {two}/" not in text[1]

    # Against one device (this process) on the same data: the batch's gradient is summed in two halves
    # there and in one here, and the Adam steps carry that rounding (measured, 2-core CPU: after 300
    # steps 3.8e-4 in a parameter and 1.5e-6 in R^2; after these 20, 4.8e-8 and R^2 equal).
    m_one = train_critic.main([*FLAGS, "--out", str(tmp_path / "one"), "--data", str(two / "dataset.npz")])
    c_one = readjax.critic.load(tmp_path / "one")
    assert _diff(c_one.params, c_two.params) < 2e-3
    np.testing.assert_allclose(m_one["r2"], m0["r2"], atol=1e-4)
    np.testing.assert_allclose(m_one["final_loss"], m0["final_loss"], rtol=1e-5)
    assert m_one["sign_agreement"] == m0["sign_agreement"] and m_one["pairs_with_sign"] == m0["pairs_with_sign"]
