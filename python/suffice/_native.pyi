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
    def state_dict(self) -> dict[str, npt.NDArray[np.float32]]: ...
    def load_state_dict(self, weights: dict[str, npt.ArrayLike]) -> None: ...

def train(
    spec: Union[str, PathLike[str], dict],
    out: Optional[Union[str, PathLike[str]]] = None,
    *,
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
def check(
    spec: Union[str, PathLike[str], dict],
    *,
    data: Optional[Union[str, PathLike[str]]] = None,
) -> dict: ...
