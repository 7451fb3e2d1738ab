"""suffice from Python: a spec trained as the command line trains it, the model at the
edges, errors that name their argument, Ctrl-C and the interpreter's lock."""

from __future__ import annotations

import _thread
import json
import os
import pathlib
import subprocess
import threading
import time

import numpy as np
import pytest

import suffice

ROOT = pathlib.Path(__file__).resolve().parents[2]


def binary() -> pathlib.Path:
    """The `suffice` binary `cargo test` built (or SUFFICE_BIN)."""
    path = pathlib.Path(os.environ.get("SUFFICE_BIN", ROOT / "target" / "debug" / "suffice"))
    assert path.is_file(), f"{path} is missing: run `cargo build` (or set SUFFICE_BIN)"
    return path


def small_spec(folder: pathlib.Path, steps: int, name: str = "run", extra: str = "") -> pathlib.Path:
    """constraints/small_csv.toml with its data named absolutely and `steps` steps."""
    text = (ROOT / "constraints" / "small_csv.toml").read_text()
    data = (ROOT / "constraints" / "data" / "small.csv").resolve()
    text = (
        text.replace("data/small.csv", str(data))
        .replace("epochs = 20", f"steps = {steps}{extra}")
        .replace('dir = "../target/suffice/runs"', 'dir = "runs"')
    )
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def rows(path: pathlib.Path):
    """The CSV's (state, action, target) columns as float64 arrays."""
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    return table[:, 0:2], table[:, 2:3], table[:, 3:5]


def test_a_spec_trains_to_the_bytes_suffice_train_writes(tmp_path):
    spec = small_spec(tmp_path, 40, extra="\nvalidation = { every = 10 }")
    run = suffice.train(spec, out=tmp_path / "py")
    cli = subprocess.run(
        [binary(), "--quiet", "train", spec, "--out", tmp_path / "cli"],
        capture_output=True,
        text=True,
    )
    assert cli.returncode in (0, 3), cli.stderr
    for name in ["checkpoint.safetensors", "metrics.csv", "best.safetensors", "training.png"]:
        assert (tmp_path / "py" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name
    # The record returned is the one written.
    written = json.loads((tmp_path / "py" / "report.json").read_text())
    assert written["report"] == run.report
    assert written["held_out"] == run.held_out
    assert (tmp_path / "py" / "report.txt").read_text() == run.text
    assert run.report["steps"] == 40 and not run.interrupted and not run.resumed
    assert run.feasible == (cli.returncode == 0)
    assert run.held_out["rows"] == 100
    # Each constraint's bound on new rows, and the kept model scored beside the last.
    for term in run.held_out["terms"][1:]:
        c = term["certificate"]
        assert c["level"] == 0.95 and c["upper"] >= term["value"], term
    assert run.kept == written.get("kept")
    if run.kept is None:
        assert any("no best model" in n for n in run.notes), run.notes
    else:
        assert run.kept["step"] == run.report["validation"]["best"]["step"]


def test_the_model_predicts_what_its_weights_compute(tmp_path):
    run = suffice.train(small_spec(tmp_path, 30), out=tmp_path / "out")
    model = run.model
    assert model.columns == {"state": ["s0", "s1"], "action": ["a0"], "target": ["f0", "f1"]}
    s, a, f = rows(ROOT / "constraints" / "data" / "small.csv")
    pred = model.predict(s, a)
    assert pred.dtype == np.float32 and pred.shape == (len(s), 2)
    # The same network written in NumPy from the weights: x Wᵀ + b, PReLU, x Wᵀ + b, ….
    w = model.state_dict()
    assert sorted(w) == [
        "net.a0.alpha", "net.a1.alpha",
        "net.l0.bias", "net.l0.weight", "net.l1.bias", "net.l1.weight",
        "net.l2.bias", "net.l2.weight",
    ]
    assert w["net.l0.weight"].shape == (32, 3) and w["net.a0.alpha"].shape == (32,)
    x = np.concatenate([s, a], axis=1).astype(np.float64)
    for k in range(3):
        x = x @ w[f"net.l{k}.weight"].T.astype(np.float64) + w[f"net.l{k}.bias"]
        if k < 2:
            x = np.where(x > 0, x, w[f"net.a{k}.alpha"] * x)
    np.testing.assert_allclose(pred, x, rtol=1e-5, atol=1e-6)
    # float32 input gives the same predictions as float64.
    np.testing.assert_array_equal(model.predict(s.astype(np.float32), a.astype(np.float32)), pred)
    # The scores the run reports on its held-out rows come from this model: its error is
    # far below the labels' own size.
    assert np.mean(np.linalg.norm(pred - f, axis=1)) < np.mean(np.linalg.norm(f, axis=1))


def test_a_standardised_model_predicts_in_the_datas_units(tmp_path):
    spec = small_spec(tmp_path, 30, name="std")
    spec.write_text(spec.read_text().replace('activation = "prelu"', 'activation = "prelu"\nstandardize = true'))
    run = suffice.train(spec, out=tmp_path / "std")
    w = run.model.state_dict()
    stats = {k: w[k] for k in w if k.startswith("standardize.")}
    assert sorted(stats) == [
        "standardize.input.mean", "standardize.input.scale",
        "standardize.target.mean", "standardize.target.scale",
    ]
    s, a, f = rows(ROOT / "constraints" / "data" / "small.csv")
    # μ_y + σ_y ⊙ net((x − μ_x) / σ_x), the statistics those of the training rows.
    x = (np.concatenate([s, a], axis=1) - stats["standardize.input.mean"]) / stats["standardize.input.scale"]
    for k in range(3):
        x = x @ w[f"net.l{k}.weight"].T.astype(np.float64) + w[f"net.l{k}.bias"]
        if k < 2:
            x = np.where(x > 0, x, w[f"net.a{k}.alpha"] * x)
    x = stats["standardize.target.mean"] + stats["standardize.target.scale"] * x
    np.testing.assert_allclose(run.model.predict(s, a), x, rtol=1e-5, atol=1e-6)
    # Of the 400 rows, the 300 trained on: the input's mean over them, not over all.
    assert not np.allclose(stats["standardize.input.mean"], np.concatenate([s, a], axis=1).mean(axis=0), atol=1e-6)


def test_weights_go_in_and_out_as_arrays(tmp_path):
    run = suffice.train(small_spec(tmp_path, 5), out=tmp_path / "out")
    s, a, _ = rows(ROOT / "constraints" / "data" / "small.csv")
    before = run.model.predict(s, a)
    weights = run.model.state_dict()
    zeroed = {k: np.zeros_like(v) for k, v in weights.items()}
    run.model.load_state_dict(zeroed)
    assert np.all(run.model.predict(s, a) == 0.0)
    run.model.load_state_dict(weights)
    np.testing.assert_array_equal(run.model.predict(s, a), before)
    # Nothing is set unless every array fits.
    bad = dict(weights)
    bad["net.l0.weight"] = np.zeros((3, 32), dtype=np.float32)
    with pytest.raises(suffice.SufficeError, match=r"net\.l0\.weight.*expected shape \[32, 3\]"):
        run.model.load_state_dict(bad)
    np.testing.assert_array_equal(run.model.predict(s, a), before)
    with pytest.raises(suffice.SufficeError, match="no variable named"):
        run.model.load_state_dict({**weights, "net.l9.weight": weights["net.l0.weight"]})
    with pytest.raises(suffice.SufficeError, match="is missing"):
        run.model.load_state_dict({k: v for k, v in weights.items() if k != "net.l1.bias"})


def test_bad_arrays_are_refused_by_name(tmp_path):
    model = suffice.train(small_spec(tmp_path, 2), out=tmp_path / "out").model
    s, a = np.zeros((4, 2)), np.zeros((4, 1))
    with pytest.raises(suffice.SufficeError, match=r"state: expected 2 columns, got shape \(4, 3\)"):
        model.predict(np.zeros((4, 3)), a)
    with pytest.raises(suffice.SufficeError, match=r"action: expected a 2-D array"):
        model.predict(s, np.zeros(4))
    with pytest.raises(suffice.SufficeError, match=r"state: expected a NumPy array of float32 or float64, got int64"):
        model.predict(np.zeros((4, 2), dtype=np.int64), a)
    with pytest.raises(suffice.SufficeError, match=r"state has 4 rows and action 3"):
        model.predict(s, np.zeros((3, 1)))
    nan = s.copy()
    nan[2, 1] = np.nan
    with pytest.raises(suffice.SufficeError, match=r"state: row 2, column 1: NaN is not a finite"):
        model.predict(nan, a)


def test_a_bad_spec_is_an_error_naming_file_line_and_field(tmp_path):
    spec = small_spec(tmp_path, 5)
    spec.write_text(spec.read_text().replace("lr = 3e-3", "lr = -1"))
    with pytest.raises(suffice.SufficeError, match=r"run\.toml:\d+:\d+.*solver\.primal"):
        suffice.check(spec)
    with pytest.raises(suffice.SufficeError, match=r"run\.toml:\d+"):
        suffice.train(spec, out=tmp_path / "out")
    assert not (tmp_path / "out").exists()
    ok = suffice.check(small_spec(tmp_path, 5, name="good"))
    assert ok["data_found"] and ok["rows"] == 400 and ok["parameters"] > 0


def test_progress_reaches_python_and_its_exception_stops_the_run(tmp_path):
    seen = []
    suffice.train(small_spec(tmp_path, 50), out=tmp_path / "a", progress=seen.append, progress_every=10)
    assert [r["step"] for r in seen] == [10, 20, 30, 40, 50]
    assert all(len(r["lambda"]) == 2 for r in seen)

    def boom(record):
        raise RuntimeError(f"stop at {record['step']}")

    with pytest.raises(RuntimeError, match="stop at 20"):
        suffice.train(small_spec(tmp_path, 1000, name="long"), out=tmp_path / "b", progress=boom, progress_every=20)
    report = json.loads((tmp_path / "b" / "report.json").read_text())["report"]
    assert report["stop"] == "interrupted" and report["steps"] == 20


def test_ctrl_c_stops_the_run_with_its_record_written_and_the_lock_is_released(tmp_path):
    spec = small_spec(tmp_path, 10_000_000)
    ticks = []
    done = threading.Event()

    def other_thread():
        # Runs only while training has released the interpreter's lock.
        while not done.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    def interrupt():
        time.sleep(1.0)
        _thread.interrupt_main()

    threads = [threading.Thread(target=other_thread), threading.Thread(target=interrupt)]
    for t in threads:
        t.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            suffice.train(spec, out=tmp_path / "out")
    finally:
        done.set()
        for t in threads:
            t.join()
    assert len(ticks) > 20, "the other thread ran while training"
    record = json.loads((tmp_path / "out" / "report.json").read_text())
    assert record["report"]["stop"] == "interrupted"
    assert 0 < record["report"]["steps"] < 10_000_000
    assert (tmp_path / "out" / "checkpoint.safetensors").is_file()
    # The run resumes from that checkpoint.
    spec.write_text(spec.read_text().replace("steps = 10000000", f"steps = {record['report']['steps'] + 5}"))
    again = suffice.train(spec, out=tmp_path / "out", resume=True)
    assert again.resumed and again.report["steps"] == record["report"]["steps"] + 5


def small_dict(steps: int) -> dict:
    """constraints/small_csv.toml as a dict, its rows given by the program."""
    import tomllib

    spec = tomllib.loads((ROOT / "constraints" / "small_csv.toml").read_text())
    spec["data"] = {"kind": "given", "held_out": 0.25}
    del spec["solver"]["epochs"]
    spec["solver"]["steps"] = steps
    return spec


def test_a_dict_spec_on_numpy_rows_is_the_run_of_the_file(tmp_path):
    s, a, f = rows(ROOT / "constraints" / "data" / "small.csv")
    by_arrays = suffice.train(small_dict(40), out=tmp_path / "arrays", state=s, action=a, target=f)
    by_file = suffice.train(small_spec(tmp_path, 40), out=tmp_path / "file")
    # The same rows, split and problem: the same run, to the checkpoint's bytes.
    for name in ["checkpoint.safetensors", "metrics.csv"]:
        assert (tmp_path / "arrays" / name).read_bytes() == (tmp_path / "file" / name).read_bytes(), name
    assert by_arrays.held_out == by_file.held_out
    # Test rows are scored, under the names given.
    named = {"state": ["x", "v"], "action": ["u"], "target": ["dx", "dv"]}
    run = suffice.train(
        small_dict(5), out=tmp_path / "test", state=s[:300], action=a[:300], target=f[:300],
        test=(s[300:], a[300:], f[300:]), columns=named,
    )
    assert run.test["rows"] == 100 and run.model.columns == named


def test_dict_specs_and_given_rows_are_refused_by_name(tmp_path):
    s, a, f = rows(ROOT / "constraints" / "data" / "small.csv")
    bad = small_dict(5)
    bad["solver"]["primal"]["lr"] = -1.0
    with pytest.raises(suffice.SufficeError, match=r"<spec dict>:\d+:\d+.*solver\.primal"):
        suffice.train(bad, out=tmp_path / "a", state=s, action=a, target=f)
    with pytest.raises(suffice.SufficeError, match=r"spec: `solver\.seed`: a <class 'NoneType'> has no TOML form"):
        suffice.train({**small_dict(5), "solver": {**small_dict(5)["solver"], "seed": None}})
    with pytest.raises(suffice.SufficeError, match=r"none were given"):
        suffice.train(small_dict(5), out=tmp_path / "b")
    with pytest.raises(suffice.SufficeError, match=r"names its own data"):
        suffice.train(small_spec(tmp_path, 5), out=tmp_path / "c", state=s, action=a, target=f)
    with pytest.raises(suffice.SufficeError, match=r"target: 399 rows, state 400"):
        suffice.train(small_dict(5), out=tmp_path / "d", state=s, action=a, target=f[1:])
    with pytest.raises(suffice.SufficeError, match=r"give all three"):
        suffice.train(small_dict(5), out=tmp_path / "e", state=s, action=a)
    nan = f.copy()
    nan[7, 1] = np.inf
    with pytest.raises(suffice.SufficeError, match=r"target: row 7, column 1: inf is not a finite"):
        suffice.train(small_dict(5), out=tmp_path / "f", state=s, action=a, target=nan)
    with pytest.raises(suffice.SufficeError, match=r"test\.action: expected a 2-D array"):
        suffice.train(small_dict(5), out=tmp_path / "g", state=s, action=a, target=f, test=(s, a[:, 0], f))
    # A test set whose widths differ from the data's is refused before training.
    with pytest.raises(suffice.SufficeError, match=r"data\.test.*target has 1 columns"):
        suffice.train(small_dict(5), out=tmp_path / "h", state=s, action=a, target=f, test=(s, a, f[:, :1]))
    assert not (tmp_path / "h" / "checkpoint.safetensors").exists()


def test_overrides_set_spec_values_as_the_command_lines_set_does(tmp_path):
    spec = small_spec(tmp_path, 40)
    run = suffice.train(spec, out=tmp_path / "py", overrides={"solver.steps": 7, "solver.seed": 4})
    assert run.report["steps"] == 7
    cli = subprocess.run(
        [binary(), "--quiet", "train", spec, "--out", tmp_path / "cli", "--set", "solver.steps=7",
         "--set", "solver.seed=4"],
        capture_output=True, text=True,
    )
    assert cli.returncode in (0, 3), cli.stderr
    ck = "checkpoint.safetensors"
    assert (tmp_path / "py" / ck).read_bytes() == (tmp_path / "cli" / ck).read_bytes()
    # On a dict spec too, and refused by key.
    s, a, f = rows(ROOT / "constraints" / "data" / "small.csv")
    eps = suffice.train(small_dict(5), out=tmp_path / "d", state=s, action=a, target=f,
                        overrides={"problem.constraints[0].epsilon": 0.5})
    assert eps.report["constraints"][0]["epsilon"] == 0.5
    with pytest.raises(suffice.SufficeError, match=r"index 5 of an array of 2"):
        suffice.check(spec, overrides={"problem.constraints[5].epsilon": 1.0})
