"""Peer baselines for the Overcooked throughput benchmark.

Two peers: JaxMARL 0.2.0's ``Overcooked`` (vmapped, ``lax.scan``) and the
reference ``overcooked`` package stepped in pure Python. Throughput is env
steps/s = batch * steps / seconds. Run as a script to print a table:
``python benchmarks/peers.py [batch ...]``.
"""

from __future__ import annotations

import dataclasses
import random
import statistics
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import tyro

JAXMARL_PIP = (
    "pip install --no-deps jaxmarl==0.2.0 jaxtyping wadler-lindig "
    "matplotlib pyparsing cycler python-dateutil kiwisolver fonttools"
)


def _jaxmarl_overcooked(layout: str):
    """Build JaxMARL's Overcooked on a named layout (imports jaxmarl lazily)."""
    # jaxmarl.environments/__init__ imports every env (jaxnav needs matplotlib)
    # and prints two lines; its mabrax module also resets sys.stdout/stderr to
    # sys.__stdout__/__stderr__ (undoing pytest's or Jupyter's capture): restore.
    out, err = sys.stdout, sys.stderr
    try:
        from flax.core.frozen_dict import FrozenDict
        from jaxmarl.environments.overcooked import Overcooked, overcooked_layouts
    except ImportError as e:
        raise ImportError(
            f"JaxMARL Overcooked is unavailable ({e}). Install it without touching "
            f"jax/flax: `{JAXMARL_PIP}`"
        ) from e
    finally:
        sys.stdout, sys.stderr = out, err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # "use OvercookedV2"
        return Overcooked(layout=FrozenDict(overcooked_layouts[layout]))


def jaxmarl_step_fn(batch: int, steps: int = 100, *, layout: str = "cramped_room",
                    auto_reset: bool = True, use_obs: bool = True):
    """Return jitted ``run(key) -> scalar`` stepping ``batch`` JaxMARL envs ``steps`` times.

    Uniformly random actions for both agents, drawn before the scan. ``auto_reset=True`` uses
    ``env.step`` (step_env + a reset computed every step, selected on done);
    False uses ``env.step_env`` (no reset). Both compute the 26-channel
    observation every step; ``use_obs=True`` folds its sum into the result so
    XLA cannot drop it (as a policy consuming it would not).
    """
    env = _jaxmarl_overcooked(layout)
    n_actions = env.num_actions
    step = env.step if auto_reset else env.step_env
    v_reset = jax.vmap(env.reset)
    v_step = jax.vmap(step)

    def body(carry, xs):
        state, acc = carry
        acts, env_keys = xs
        actions = {"agent_0": acts[:, 0], "agent_1": acts[:, 1]}
        obs, state, rew, done, info = v_step(env_keys, state, actions)
        acc = acc + rew["agent_0"].sum() + info["shaped_reward"]["agent_0"].sum()
        acc = acc + done["__all__"].sum()
        if use_obs:
            acc = acc + obs["agent_0"].sum() + obs["agent_1"].sum()
        return (state, acc), None

    @jax.jit
    def run(key):
        # Random actions (and the per-env keys JaxMARL's step takes) are drawn for all steps at
        # once before the scan, so the scan body times the environment, not the RNG.
        k_reset, k_act, k_env = jax.random.split(key, 3)
        _, state = v_reset(jax.random.split(k_reset, batch))
        acts = jax.random.randint(k_act, (steps, batch, 2), 0, n_actions)
        env_keys = jax.random.split(k_env, steps * batch).reshape(steps, batch, -1)  # raw uint32 keys
        acc = jnp.zeros((), jnp.float32)
        (_, acc), _ = jax.lax.scan(body, (state, acc), (acts, env_keys))
        return acc

    return run


def time_jitted(run, reps: int = 5) -> tuple[float, float]:
    """Time ``run(key)``: (median seconds of ``reps`` calls, first-call seconds incl. compile)."""
    t0 = time.perf_counter()
    jax.block_until_ready(run(jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(reps):
        key = jax.random.PRNGKey(i + 1)
        t0 = time.perf_counter()
        jax.block_until_ready(run(key))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), compile_s


def reference_steps_per_second(layout: str = "cramped_room", n_steps: int = 20000,
                               seed: int = 0) -> float:
    """Steps/s of the reference ``overcooked`` MDP in pure Python (random joint actions).

    Dynamics only (``get_state_transition``, no featurization); resets to the
    standard start state every 400 steps or on a terminal state.
    """
    from overcooked import Action, OvercookedGridworld

    mdp = OvercookedGridworld.from_layout_name(layout)
    rng = random.Random(seed)
    acts = Action.ALL_ACTIONS
    state = mdp.get_standard_start_state()
    t0 = time.perf_counter()
    for t in range(n_steps):
        if t % 400 == 0 or mdp.is_terminal(state):
            state = mdp.get_standard_start_state()
        joint = (rng.choice(acts), rng.choice(acts))
        state, _ = mdp.get_state_transition(state, joint)
    return n_steps / (time.perf_counter() - t0)


def main(batches=(1, 64, 1024, 4096), steps: int = 100, reps: int = 5) -> None:
    """Print a steps/s table for JaxMARL at ``batches`` and the reference."""
    variants = (("jaxmarl step", True, True), ("jaxmarl step_env", False, True),
                ("step_env, obs unused", False, False))
    rows = []
    for b in batches:
        for name, auto_reset, use_obs in variants:
            run = jaxmarl_step_fn(b, steps, auto_reset=auto_reset, use_obs=use_obs)
            med, comp = time_jitted(run, reps)
            rows.append((name, b, b * steps / med, comp))
            print(*rows[-1], flush=True)
    rows.append(("reference (python)", 1, reference_steps_per_second(), 0.0))
    print(f"\ndevice: {jax.devices()[0]}  steps={steps} reps={reps}")
    print(f"{'peer':<22}{'batch':>8}{'steps/s':>14}{'compile s':>11}")
    for name, b, sps, comp in rows:
        print(f"{name:<22}{b:>8}{sps:>14,.0f}{comp:>11.2f}")


@dataclasses.dataclass(frozen=True)
class Config:
    """JaxMARL's Overcooked and the reference overcooked_ai, steps per second."""
    batches: tyro.conf.Positional[tuple[int, ...]] = (1, 64, 1024, 4096)   # envs under vmap, one row each


if __name__ == "__main__":
    from readjax.config import guard, parse
    guard(lambda argv: main(parse(Config, argv, description=__doc__.split("\n")[0]).batches))
