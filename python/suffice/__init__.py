"""Sufficiently accurate model learning from Python: the Rust core of ``suffice`` with
NumPy at the edges.

``suffice.train("spec.toml")`` runs a TOML spec exactly as ``suffice train spec.toml``
does (the same checkpoint, metrics and report bytes) and returns a :class:`Run` whose
``model`` predicts on NumPy arrays and gives its weights as a dict of arrays.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence, Union

from . import _native
from ._native import ActionSolver, HorizonPolicy, Model, SqpPolicy, SufficeError

__all__ = [
    "ActionSolver",
    "Dataset",
    "HorizonPolicy",
    "Model",
    "Run",
    "SqpPolicy",
    "SufficeError",
    "Transitions",
    "check",
    "train",
    "__version__",
]
__version__ = _native.__version__

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Run:
    """A finished (or interrupted) run: what ``report.json`` holds, and the model."""

    #: The spec file.
    spec: str
    #: The run's folder (checkpoint, metrics, report, plot).
    out: str
    #: The solver's report: steps, stop reason, objective, each constraint's value, λ
    #: and whether it is met (``report["constraints"]``), the infeasibility diagnosis.
    report: dict
    #: Scores on the held-out rows (``None`` when nothing is held out).
    held_out: Optional[dict]
    #: Scores on the spec's test rows (``None`` without ``data.test``).
    test: Optional[dict]
    #: ``report.txt``: the report as the command line prints it.
    text: str
    #: Whether the run continued from the folder's checkpoint.
    resumed: bool
    #: Whether it was stopped (Ctrl-C) before its step limit.
    interrupted: bool
    #: Whether every constraint is met on the training rows, as the report judges it
    #: (the command line's exit code 0).
    feasible: bool
    #: The trained model.
    model: Model
    #: What to know about how the run went.
    notes: list = field(default_factory=list)
    #: For an episode log: episodes, rows, transitions and what was dropped.
    episodes: Optional[dict] = None
    #: The model validation kept (``best.safetensors``): its file, step, and held-out
    #: and test scores (``None`` without validation or when no scoring met every
    #: constraint; a note then says so). Every constraint in ``held_out``, ``test`` and
    #: here carries its ``certificate``: the bound on new rows and its verdict.
    kept: Optional[dict] = None

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class Dataset:
    """Rows to learn from: ``state``, ``action`` and ``target`` as ``float32`` arrays of
    one row per sample, and ``columns`` naming each block's columns. Give one to
    :func:`train` as ``rows=`` (a spec whose data is ``{"kind": "given"}``).

    >>> import numpy as np
    >>> d = Dataset.from_numpy(np.zeros((5, 2)), np.ones((5, 1)), np.zeros((5, 2)))
    >>> len(d), d.state.dtype, d.columns["action"]
    (5, dtype('float32'), ['a0'])
    >>> Dataset.from_numpy(np.full((2, 1), np.nan), np.ones((2, 1)), np.ones((2, 1)))
    Traceback (most recent call last):
      ...
    suffice.SufficeError: state: row 0, column 0: NaN is not a finite float32
    >>> d = Dataset.from_file("constraints/data/small.csv", state=["s0", "s1"],
    ...                       action=["a0"], target=["f0", "f1"])
    >>> d.state.shape, d.target.shape
    ((400, 2), (400, 2))
    """

    state: Any
    action: Any
    target: Any
    columns: dict

    @classmethod
    def from_numpy(cls, state: Any, action: Any, target: Any, columns: Optional[dict] = None) -> "Dataset":
        """Checks NumPy rows as training would (2-D float arrays, finite, one row of each
        per sample, one name per column: ``s0…``, ``a0…``, ``f0…`` unless ``columns``
        names them) and keeps them as ``float32``."""
        return cls._of(_native.check_rows(state, action, target, columns))

    @classmethod
    def from_file(
        cls,
        path: PathLike,
        *,
        state: Optional[Sequence[str]] = None,
        action: Optional[Sequence[str]] = None,
        target: Optional[Sequence[str]] = None,
    ) -> "Dataset":
        """Reads a CSV file (its named ``state``, ``action`` and ``target`` columns) or a
        safetensors data set (``.safetensors``, its own names) through the same checks
        as ``data = { kind = "csv" }`` and ``"safetensors"``."""
        names = lambda v: None if v is None else list(v)
        return cls._of(
            _native.read_rows(os.fspath(path), state=names(state), action=names(action), target=names(target))
        )

    @classmethod
    def _of(cls, d: dict) -> "Dataset":
        return cls(state=d["state"], action=d["action"], target=d["target"], columns=d["columns"])

    def __len__(self) -> int:
        return len(self.state)


@dataclass(frozen=True)
class Transitions:
    """An episode log made into transitions as ``data = { kind = "episodes" }`` makes
    them: ``data`` (the state, the action and the label: the change of state, or the
    next state, ``horizon`` steps on, never across an episode's end), each row's
    ``episode`` and the ``summary`` (episodes, rows, transitions, what was dropped).

    >>> t = Transitions.from_lerobot("tests/fixtures/lerobot")
    >>> t.summary["episodes"], len(t.data), t.data.columns["state"]
    (3, 12, ['observation.state[0]', 'observation.state[1]'])
    """

    data: Dataset
    episode: Any
    summary: dict

    @classmethod
    def from_path(
        cls,
        path: PathLike,
        *,
        state: Sequence[str],
        action: Sequence[str],
        episode: str = "episode_index",
        order: Optional[str] = "frame_index",
        done: Optional[str] = None,
        label: str = "delta",
        horizon: int = 1,
    ) -> "Transitions":
        """Reads a log as CSV, ``.npz``, a folder of ``.npy`` files, one Parquet file or a
        LeRobot data set (a folder with ``meta/info.json``); ``label`` is ``"delta"`` or
        ``"next_state"``. Links out of a data folder, FIFOs, gaps in ``order`` and sizes
        a file cannot back are refused, naming the file."""
        t = _native.read_episodes(
            os.fspath(path),
            state=list(state),
            action=list(action),
            episode=episode,
            order=order,
            done=done,
            label=label,
            horizon=horizon,
        )
        return cls(data=Dataset._of(t), episode=t["episode"], summary=t["summary"])

    @classmethod
    def from_lerobot(
        cls,
        path: PathLike,
        *,
        state: Sequence[str] = ("observation.state",),
        action: Sequence[str] = ("action",),
        label: str = "delta",
        horizon: int = 1,
    ) -> "Transitions":
        """:meth:`from_path` with LeRobot's column names."""
        return cls.from_path(path, state=state, action=action, label=label, horizon=horizon)


def _spec(spec: Union[PathLike, dict]):
    return dict(spec) if isinstance(spec, dict) else os.fspath(spec)


def train(
    spec: Union[PathLike, dict],
    out: Optional[PathLike] = None,
    *,
    overrides: Optional[dict] = None,
    resume: bool = False,
    allow_changed: Sequence[str] = (),
    checkpoint_every: Optional[int] = None,
    data: Optional[PathLike] = None,
    device: Optional[str] = None,
    rows: Optional[Dataset] = None,
    state: Any = None,
    action: Any = None,
    target: Any = None,
    test: Optional[tuple] = None,
    columns: Optional[dict] = None,
    progress: Optional[Callable[[dict], Any]] = None,
    progress_every: int = 100,
) -> Run:
    """Trains the spec's model as ``suffice train`` does and returns the :class:`Run`.

    ``spec`` is a TOML file or a dict with the same tables and names (relative paths and
    ``outputs.dir`` are then taken from the working folder). ``overrides`` sets values by
    dotted key first, as ``suffice train --set`` does: ``{"solver.seed": 4, "name":
    "seed-4", "problem.constraints[0].epsilon": 0.05}``. ``state``, ``action`` and
    ``target`` (2-D float arrays with one row per sample) are the rows of a spec whose
    data is ``{"kind": "given", "held_out": …}`` (a dict spec without ``data`` gets
    ``{"kind": "given"}``); ``test`` is ``(state, action, target)`` of its test rows, and
    ``columns`` may name the columns (``{"state": [...], ...}``). ``rows`` gives them as
    a :class:`Dataset` instead (``test`` may be one too).

    ``out`` replaces the spec's ``outputs.dir/<name>``; ``resume`` continues from the
    folder's checkpoint (refused if the run differs, unless the part is named in
    ``allow_changed``: ``"problem"``, ``"solver"``, ``"data"``, ``"split"``,
    ``"device"``); ``data`` reads another data file; ``device`` is ``"cpu"``,
    ``"cuda:N"`` or ``"metal"``. ``progress`` is called every ``progress_every`` steps
    with the step's record (``step``, ``objective``, ``lagrangian``, ``constraints``,
    ``lambda``); an exception it raises stops the run (its record is written) and is
    raised here. The interpreter's lock is released while training; Ctrl-C stops the run
    before its next step, writes its checkpoint and record, and raises
    ``KeyboardInterrupt``.

    >>> run = train("constraints/small_csv.toml", out="target/suffice/python-doc")
    >>> run.report["stop"], run.report["steps"], [c["name"] for c in run.report["constraints"]]
    ('max_steps', 100, ['small_label_error', 'edge_huber'])
    >>> run.resumed, run.interrupted, sorted(run.held_out)
    (False, False, ['all_met', 'all_met_with_confidence', 'rows', 'terms', 'unmeasured'])
    """
    if rows is not None:
        if state is not None or action is not None or target is not None:
            raise SufficeError("rows: give a Dataset or state, action and target arrays, not both")
        state, action, target, columns = rows.state, rows.action, rows.target, rows.columns
    if isinstance(test, Dataset):
        test = (test.state, test.action, test.target)
    if isinstance(spec, dict) and state is not None and "data" not in spec:
        spec = {**spec, "data": {"kind": "given"}}
    doc, model = _native.train(
        _spec(spec),
        None if out is None else os.fspath(out),
        overrides=overrides,
        resume=resume,
        allow_changed=list(allow_changed),
        checkpoint_every=checkpoint_every,
        data=None if data is None else os.fspath(data),
        device=device,
        state=state,
        action=action,
        target=target,
        test=test,
        columns=columns,
        progress=progress,
        progress_every=progress_every,
    )
    return Run(
        spec=doc["spec"],
        out=doc["out"],
        report=doc["report"],
        held_out=doc.get("held_out"),
        test=doc.get("test"),
        text=doc["text"],
        resumed=doc["resumed"],
        interrupted=doc["interrupted"],
        feasible=doc["feasible"],
        model=model,
        notes=list(doc["notes"]),
        episodes=doc.get("episodes"),
        kept=doc.get("kept"),
    )


def check(
    spec: Union[PathLike, dict], *, overrides: Optional[dict] = None, data: Optional[PathLike] = None
) -> dict:
    """Checks a spec as ``suffice check`` does; ``{"rows", "parameters", "bytes",
    "data_found", "far_above_epsilon"}`` on success (the last: constraints whose value at
    the initial weights is over 100 × their ε, each ``{"name", "value", "epsilon"}``), :class:`SufficeError` naming the file, line and field
    otherwise.

    >>> check("constraints/small_csv.toml")["rows"]
    400
    >>> check({"name": "x"})
    Traceback (most recent call last):
      ...
    suffice.SufficeError: ...missing field `data`...
    """
    return _native.check(_spec(spec), overrides=overrides, data=None if data is None else os.fspath(data))
