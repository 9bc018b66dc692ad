"""Every local device through jax.sharding: one device changes nothing; 8
simulated CPU devices give the one-device results (tests/sharding_check.py, in a subprocess: the
device count is fixed when jax is imported)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from readjax import sharding

ROOT = Path(__file__).resolve().parents[1]


def test_one_device_changes_nothing():
    assert len(jax.local_devices()) == 1 and sharding.mesh() is None and sharding.size() == 1
    x = {"a": jnp.arange(3)}
    assert sharding.replicate(x) is x and sharding.shard_leading(x) is x
    assert sharding.constrain_rows(x["a"], None) is x["a"]
    fn = lambda t: t       # noqa: E731
    assert sharding.over_rows(fn)(x) is x
    padded, n = sharding.pad_rows({"a": jnp.arange(5)}, 4)
    assert n == 5 and padded["a"].tolist() == [0, 1, 2, 3, 4, 4, 4, 4]


@pytest.mark.slow       # a subprocess of 8 CPU devices trains
def test_eight_devices_give_the_one_device_results(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8", WANDB_MODE="disabled",
               PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    env.pop("READJAX_DEVICES", None)
    p = subprocess.run([sys.executable, str(ROOT / "tests" / "sharding_check.py"), str(tmp_path)], env=env,
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    lines = [line for line in p.stdout.splitlines() if line.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(lines[-1][len("RESULT "):])
    print(r)
    # Collection: the same dataset, bit for bit (every episode is computed on one device either way).
    assert r["dataset_rows"][0] == r["dataset_rows"][1] and r["dataset_diff"] == 0.0 and r["meta_equal"]
    # Training, 30 Adam steps in two chunks: data parallel (batch rows split, gradients all-reduced)
    # to 1e-5 in every parameter (measured 1.9e-8; 4.5e-8 after 300 steps); --seeds 8 (one device:
    # lax.map; 8: the seed axis split and vmapped) to 1e-4 (3.0e-8; 1.5e-5 after 300); --seeds 3
    # (each seed's batch rows split) to 1e-4 (3.0e-8; 1.5e-5 after 300).
    assert r["params_diff"] < 1e-5 and r["r2_diff"] < 1e-5
    np.testing.assert_allclose(r["loss"][0], r["loss"][1], rtol=1e-5)
    assert r["seeds8_params_diff"] < 1e-4 and r["seeds8_loss_diff"] < 1e-6
    assert r["seeds3_params_diff"] < 1e-4 and r["seeds3_loss_diff"] < 1e-6
    assert r["seeds3_vs_fit_params_diff"] < 1e-4        # seed 0 of the program is fit's seed 0, on 8 devices too
    # Scores: the critic's advantages of 16 states split over the devices to 1e-6; the sign check
    # (its rollouts padded from 6 states and 12 rollouts to 8 and 16) the same.
    assert r["scores_diff"] < 1e-6
    assert r["agreement"][0] == r["agreement"][1] and r["agreement_pairs"][0] == r["agreement_pairs"][1]
    assert r["agreement_mc_diff"] < 1e-6
