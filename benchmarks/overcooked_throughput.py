"""Overcooked environment steps per second: readjax vs JaxMARL vs the reference overcooked_ai.

All JAX variants: `batch` envs under vmap, `steps` steps under one lax.scan, uniformly random
actions drawn for all steps before the scan (so the RNG is not what is timed at small batch), a scalar checksum of rewards/dones returned so XLA keeps the
work. Timing: the first call (compile) separately, then the median of `reps` calls.

  readjax step           env.step (state, reward, done, info incl. shaped rewards)
  readjax step+reset     the same plus reset-on-done, like JaxMARL's env.step
  jaxmarl step           JaxMARL's env.step (auto-reset, 26-channel obs computed and used)
  jaxmarl step_env       env.step_env (no reset), obs used
  jaxmarl step_env, obs unused  the strongest JaxMARL number: XLA drops the obs

Usage: python benchmarks/overcooked_throughput.py [--batches 1 64 1024 4096] [--steps 100]
Prints one table last; ratios are readjax / peer at the same batch, measured in this run.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(__file__))
import peers  # noqa: E402

import readjax.envs  # noqa: E402
from readjax.config import guard, parse  # noqa: E402


def readjax_step_fn(batch: int, steps: int = 100, *, task: str = "overcooked/cramped_room",
                    auto_reset: bool = False):
    env = readjax.envs.make(task, stop_on_delivery=False, horizon=400)
    start = env.reset()
    v_step = jax.vmap(env.step)

    def body(carry, acts):
        state, acc = carry
        state, reward, done, info = v_step(state, acts)
        if auto_reset:
            state = jax.tree.map(lambda s, r: jnp.where(done.reshape((-1,) + (1,) * (s.ndim - 1)), r, s),
                                 state, start)
        acc = acc + reward.sum() + info["shaped_reward"][:, 0].sum() + done.sum()
        return (state, acc), None

    @jax.jit
    def run(key):
        state = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), start)
        acts = jax.random.randint(key, (steps, batch, env.n_agents), 0, 6)
        (_, acc), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32)), acts)
        return acc

    return run


@dataclasses.dataclass(frozen=True)
class Config:
    """Overcooked environment steps per second."""
    batches: tuple[int, ...] = (1, 64, 1024, 4096)   # envs under vmap, one row each
    steps: int = 100                # steps under one lax.scan per call
    reps: int = 5                   # timed calls per row (median)
    jaxmarl: bool = True            # time the JaxMARL peer (--no-jaxmarl skips it)
    reference_steps: int = 20000    # steps of the reference overcooked_ai in Python (0 skips it)


def main(argv=None) -> None:
    args = parse(Config, argv, description=__doc__.split("\n")[0], bool_values=False)

    variants = [("readjax step", lambda b: readjax_step_fn(b, args.steps)),
                ("readjax step+reset", lambda b: readjax_step_fn(b, args.steps, auto_reset=True))]
    if args.jaxmarl:
        variants += [
            ("jaxmarl step", lambda b: peers.jaxmarl_step_fn(b, args.steps)),
            ("jaxmarl step_env", lambda b: peers.jaxmarl_step_fn(b, args.steps, auto_reset=False)),
            ("jaxmarl step_env,noobs", lambda b: peers.jaxmarl_step_fn(b, args.steps, auto_reset=False,
                                                                       use_obs=False)),
        ]
    rows = {}
    for b in args.batches:
        for name, make in variants:
            med, comp = peers.time_jitted(make(b), args.reps)
            rows[name, b] = (b * args.steps / med, comp)
            print(f"{name:<24}{b:>8}{rows[name, b][0]:>16,.0f} steps/s  compile {comp:.1f}s", flush=True)
    ref = peers.reference_steps_per_second(n_steps=args.reference_steps) if args.reference_steps else float("nan")

    print(f"\n## Overcooked cramped_room, random actions, {args.steps} steps under lax.scan, "
          f"median of {args.reps}; device {jax.devices()[0].device_kind} ({jax.default_backend()})")
    print(f"reference overcooked_ai (Python, 1 env): {ref:,.0f} steps/s\n")
    names = [n for n, _ in variants]
    print("| batch | " + " | ".join(names) + " | readjax / best JaxMARL | readjax / reference |")
    print("|---|" + "---|" * (len(names) + 2))
    for b in args.batches:
        cells = [f"{rows[n, b][0]:,.0f}" for n in names]
        ours = rows["readjax step", b][0]
        peer = max((rows[n, b][0] for n in names if n.startswith("jaxmarl")), default=float("nan"))
        print(f"| {b} | " + " | ".join(cells) + f" | {ours / peer:.2f}x | {ours / ref:,.0f}x |")
    print("\ncompile seconds: " + ", ".join(f"{n}@{b}: {rows[n, b][1]:.1f}" for n, b in rows))


if __name__ == "__main__":
    guard(main)
