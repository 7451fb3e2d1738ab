"""MuJoCo's inverted pendulum (gymnasium's InvertedPendulum-v5) balanced by receding-horizon
control through a model learned with suffice from the environment's own transitions.

1. Random forces in [-3, 3] on the cart: transitions (observation, force) -> change of
   the observation, restarted whenever the pole falls.
2. A sufficiently accurate model (Eq. 5): the normalized error where a change is large,
   the absolute error of the small changes bounded, trained from the NumPy arrays.
3. SqpPolicy through it (horizon 10, the force limits), one decision per 0.04 s step, for
   one whole episode of up to 1000 steps; the random forces of step 1 keep the pole up
   for a few dozen steps at most.

Run: target/python/bin/python python/examples/inverted_pendulum.py [--steps 1000]
(after `bash python/test.sh`; `pip install "gymnasium[mujoco]"` into target/python).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile

import gymnasium as gym
import numpy as np

import suffice


def collect(env, steps: int, rng: np.random.Generator):
    obs, _ = env.reset(seed=0)
    s, a, f, lengths, length = [], [], [], [], 0
    for _ in range(steps):
        u = rng.uniform(-3.0, 3.0, size=1)
        nxt, _, terminated, truncated, _ = env.step(u.astype(np.float32))
        s.append(obs), a.append(u), f.append(nxt - obs)
        obs, length = nxt, length + 1
        if terminated or truncated:
            obs, _ = env.reset()
            lengths.append(length)
            length = 0
    return np.array(s), np.array(a), np.array(f), lengths


def spec(steps: int) -> dict:
    small = {"kind": "norm_below", "block": "target", "delta": 0.05}
    return {
        "name": "inverted_pendulum",
        "data": {"kind": "given", "held_out": 0.1},
        "model": {"hidden": [64, 64], "activation": "tanh"},
        "problem": {
            "objective": {
                "function": {"kind": "normalized_error"},
                "region": {"kind": "norm_at_least", "block": "target", "delta": 0.05},
            },
            "constraints": [{
                "name": "small_changes",
                "function": {"kind": "error_norm"},
                "region": small,
                "epsilon": 0.002,
            }],
        },
        "solver": {"primal": {"kind": "adam", "lr": 2e-3}, "batch_size": 256, "steps": steps, "seed": 0},
        "outputs": {"plot": False},
    }


def balance(env, model, steps: int, seed: int) -> tuple[int, list]:
    ctrl = suffice.SqpPolicy(
        model, 10, [-3.0], [3.0],
        reference=[0.0, 0.0, 0.0, 0.0], state_weight=[0.1, 10.0, 0.01, 0.1],
        action_weight=[0.01], final_weight=[1.0, 100.0, 0.1, 1.0], increment=True,
    )
    obs, _ = env.reset(seed=seed)
    outcomes = []
    for t in range(steps):
        d = ctrl.decide([float(x) for x in obs])
        outcomes.append(d["status"]["outcome"])
        obs, _, terminated, truncated, _ = env.step(np.array(d["action"], dtype=np.float32))
        if terminated or truncated:
            return t + 1, outcomes
    return steps, outcomes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--train-steps", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args()
    env = gym.make("InvertedPendulum-v5")
    s, a, f, lengths = collect(env, args.samples, np.random.default_rng(0))
    print(f"random forces: {len(lengths)} episodes, median length {statistics.median(lengths)} steps")
    with tempfile.TemporaryDirectory() as out:
        run = suffice.train(spec(args.train_steps), out=out, state=s, action=a, target=f)
    c = run.report["constraints"][0]
    print(f"model: held-out objective {run.held_out['terms'][0]['value']:.4f}, "
          f"small-change error {c['value']:.5f} (ε = {c['epsilon']}, met: {c['satisfied']})")
    for episode in range(args.episodes):
        held, outcomes = balance(env, run.model, args.steps, seed=100 + episode)
        solved = outcomes.count("converged")
        print(f"episode {episode + 1}: balanced {held} of {args.steps} steps, "
              f"{solved} of {len(outcomes)} decisions solved to KKT 1e-6")


if __name__ == "__main__":
    main()
