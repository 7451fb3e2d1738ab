"""Type stubs of the compiled module (checked against it by tests/test_stubs.py)."""

from os import PathLike
from typing import Any, Callable, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

class SufficeError(Exception):
    """A refused spec, data set, option or array: the message names the file, field, row
    or argument."""

class Model:
    """A model trained by ``suffice.train``."""

    @property
    def columns(self) -> dict[str, list[str]]: ...
    def predict(self, state: npt.ArrayLike, action: npt.ArrayLike) -> npt.NDArray[np.float32]: ...
    def state_dict(self, *, torch_names: bool = False) -> dict[str, npt.NDArray[np.float32]]: ...
    def load_state_dict(self, weights: dict[str, npt.ArrayLike]) -> None: ...

class SqpPolicy:
    """Receding-horizon control through a trained MLP by SQP, its problem declared by
    keyword: quadratic tracking costs, action bounds, state boxes and linear rows on every
    step, a final box."""

    def __init__(
        self,
        model: Model,
        horizon: int,
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        reference: Sequence[float],
        state_weight: Sequence[float],
        action_weight: Sequence[float],
        final_weight: Sequence[float],
        state_lower: Optional[Sequence[float]] = None,
        state_upper: Optional[Sequence[float]] = None,
        linear: Optional[Sequence[Sequence[float]]] = None,
        linear_bound: Optional[Sequence[float]] = None,
        final_lower: Optional[Sequence[float]] = None,
        final_upper: Optional[Sequence[float]] = None,
        increment: bool = False,
        smoothing: Optional[float] = None,
        iterations: int = 50,
        kkt_tol: float = 1e-6,
        stage_cost: Optional[Callable[[int, list[float], list[float]], tuple]] = None,
        final_cost: Optional[Callable[[list[float]], tuple]] = None,
    ) -> None: ...
    @property
    def horizon(self) -> int: ...
    def decide(self, state: Sequence[float], guess: Optional[Sequence[float]] = None) -> dict: ...
    def reset(self) -> None: ...

class HorizonPolicy:
    """Receding-horizon control through a trained MLP by Algorithm 2 (primal steps on the
    plan, dual ascent on the multipliers), its problem declared as SqpPolicy's."""

    def __init__(
        self,
        model: Model,
        horizon: int,
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        reference: Sequence[float],
        state_weight: Sequence[float],
        action_weight: Sequence[float],
        final_weight: Sequence[float],
        state_lower: Optional[Sequence[float]] = None,
        state_upper: Optional[Sequence[float]] = None,
        linear: Optional[Sequence[Sequence[float]]] = None,
        linear_bound: Optional[Sequence[float]] = None,
        final_lower: Optional[Sequence[float]] = None,
        final_upper: Optional[Sequence[float]] = None,
        increment: bool = False,
        smoothing: Optional[float] = None,
        step: str = "adam",
        lr: float = 0.05,
        dual_lr: float = 0.5,
        iterations: int = 100,
        kkt_tol: float = 1e-6,
        stop_when_solved: bool = False,
        stage_cost: Optional[Callable[[int, list[float], list[float]], tuple]] = None,
        final_cost: Optional[Callable[[list[float]], tuple]] = None,
    ) -> None: ...
    @property
    def horizon(self) -> int: ...
    def decide(self, state: Sequence[float], guess: Optional[Sequence[float]] = None) -> dict: ...
    def reset(self) -> None: ...

class ActionSolver:
    """The paper's one-step controller: Algorithm 2 on the action through a trained MLP,
    a quadratic cost on the predicted next state and the action, action bounds and
    optional bounds on the next state (HorizonPolicy at a horizon of one step)."""

    def __init__(
        self,
        model: Model,
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        reference: Sequence[float],
        weight: Sequence[float],
        action_weight: Sequence[float],
        state_lower: Optional[Sequence[float]] = None,
        state_upper: Optional[Sequence[float]] = None,
        increment: bool = False,
        smoothing: Optional[float] = None,
        step: str = "adam",
        lr: float = 0.05,
        dual_lr: float = 0.5,
        iterations: int = 100,
        kkt_tol: float = 1e-6,
        stop_when_solved: bool = False,
    ) -> None: ...
    def decide(self, state: Sequence[float], guess: Optional[Sequence[float]] = None) -> dict: ...
    def reset(self) -> None: ...

def train(
    spec: Union[str, PathLike[str], dict],
    out: Optional[Union[str, PathLike[str]]] = None,
    *,
    overrides: Optional[dict] = None,
    resume: bool = False,
    allow_changed: Sequence[str] = ...,
    checkpoint_every: Optional[int] = None,
    data: Optional[Union[str, PathLike[str]]] = None,
    device: Optional[str] = None,
    state: Optional[npt.ArrayLike] = None,
    action: Optional[npt.ArrayLike] = None,
    target: Optional[npt.ArrayLike] = None,
    test: Optional[Tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]] = None,
    columns: Optional[dict[str, list[str]]] = None,
    progress: Optional[Callable[[dict], Any]] = None,
    progress_every: int = 100,
) -> Tuple[dict, Model]: ...
def read_rows(
    path: Union[str, PathLike[str]],
    *,
    state: Optional[Sequence[str]] = None,
    action: Optional[Sequence[str]] = None,
    target: Optional[Sequence[str]] = None,
) -> dict: ...
def read_episodes(
    path: Union[str, PathLike[str]],
    *,
    state: Sequence[str],
    action: Sequence[str],
    episode: str = "episode_index",
    order: Optional[str] = None,
    done: Optional[str] = None,
    label: str = "delta",
    horizon: int = 1,
) -> dict: ...
def check_rows(
    state: npt.ArrayLike,
    action: npt.ArrayLike,
    target: npt.ArrayLike,
    columns: Optional[dict[str, list[str]]] = None,
) -> dict: ...
def check(
    spec: Union[str, PathLike[str], dict],
    *,
    overrides: Optional[dict] = None,
    data: Optional[Union[str, PathLike[str]]] = None,
) -> dict: ...
