"""MuJoCo's InvertedPendulum-v5 (gymnasium) balanced for a whole episode by SqpPolicy
through a model trained from the environment's transitions: the example
`python/examples/inverted_pendulum.py` (its first episode)."""

from __future__ import annotations

import importlib.util
import pathlib
import tempfile

import gymnasium as gym
import numpy as np

import suffice

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "inverted_pendulum.py"


def example():
    spec = importlib.util.spec_from_file_location("inverted_pendulum", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_learned_model_balances_mujocos_inverted_pendulum():
    ex = example()
    env = gym.make("InvertedPendulum-v5")
    s, a, f, lengths = ex.collect(env, 20000, np.random.default_rng(0))
    assert np.median(lengths) < 20  # random forces drop the pole within a few steps
    with tempfile.TemporaryDirectory() as out:
        run = suffice.train(ex.spec(4000), out=out, state=s, action=a, target=f)
    assert run.report["constraints"][0]["satisfied"] is True
    held, outcomes = ex.balance(env, run.model, 1000, seed=100)
    assert held == 1000, f"the pole fell after {held} steps"
    assert outcomes.count("converged") >= 950, outcomes.count("converged")
