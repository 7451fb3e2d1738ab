"""The crate's readers from Python: data sets and episode logs as NumPy arrays through the
core's gate, each refusal a SufficeError naming the file; a Dataset trains as its arrays."""

from __future__ import annotations

import os
import pathlib
import shutil

import numpy as np
import pytest

import suffice
from test_train import ROOT, rows, small_dict

SMALL = ROOT / "constraints" / "data" / "small.csv"
LEROBOT = ROOT / "tests" / "fixtures" / "lerobot"


def test_a_csv_file_reads_as_its_columns():
    d = suffice.Dataset.from_file(SMALL, state=["s0", "s1"], action=["a0"], target=["f0", "f1"])
    s, a, f = rows(SMALL)
    assert d.columns == {"state": ["s0", "s1"], "action": ["a0"], "target": ["f0", "f1"]}
    np.testing.assert_array_equal(d.state, s.astype(np.float32))
    np.testing.assert_array_equal(d.target, f.astype(np.float32))
    with pytest.raises(suffice.SufficeError, match="no such column"):
        suffice.Dataset.from_file(SMALL, state=["nope"], action=["a0"], target=["f0"])
    with pytest.raises(suffice.SufficeError, match="needs `state`"):
        suffice.Dataset.from_file(SMALL)


def test_a_dataset_trains_as_its_arrays(tmp_path):
    s, a, f = rows(SMALL)
    by_arrays = suffice.train(small_dict(20), out=tmp_path / "arrays", state=s, action=a, target=f)
    d = suffice.Dataset.from_numpy(s, a, f)
    by_rows = suffice.train(small_dict(20), out=tmp_path / "rows", rows=d)
    for name in ["checkpoint.safetensors", "metrics.csv"]:
        assert (tmp_path / "arrays" / name).read_bytes() == (tmp_path / "rows" / name).read_bytes()
    assert by_rows.report["steps"] == by_arrays.report["steps"] == 20
    with pytest.raises(suffice.SufficeError, match="not both"):
        suffice.train(small_dict(5), out=tmp_path / "both", rows=d, state=s, action=a, target=f)


def test_a_lerobot_set_reads_as_the_spec_reads_it_and_its_gate_holds(tmp_path):
    t = suffice.Transitions.from_lerobot(LEROBOT)
    assert t.summary == {
        "episodes": 3,
        "rows": 15,
        "transitions": 12,
        "at_episode_end": 3,
        "across_done": 0,
    }
    assert t.data.state.shape == (12, 2) and t.data.action.shape == (12, 1)
    assert sorted(set(t.episode.tolist())) == [0, 1, 2]
    # The label is the change of state, frame to frame within an episode.
    np.testing.assert_allclose(t.data.target[0], t.data.state[1] - t.data.state[0], atol=1e-6)
    # A chunk file as a link out of the set: refused, naming it.
    copy = tmp_path / "set"
    shutil.copytree(LEROBOT, copy)
    chunk = copy / "data" / "chunk-000" / "episode_000001.parquet"
    outside = tmp_path / "outside.parquet"
    chunk.rename(outside)
    chunk.symlink_to(outside)
    with pytest.raises(suffice.SufficeError, match="outside the data folder"):
        suffice.Transitions.from_lerobot(copy)
    # A FIFO as the chunk: refused at once, not waited on.
    chunk.unlink()
    os.mkfifo(chunk)
    with pytest.raises(suffice.SufficeError, match="not a regular file"):
        suffice.Transitions.from_lerobot(copy)
    with pytest.raises(suffice.SufficeError, match="neither"):
        suffice.Transitions.from_lerobot(LEROBOT, label="next")
