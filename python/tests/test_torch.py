"""The weights in and out of PyTorch: the same MLP written with PyTorch's layers loads
`state_dict(torch_names=True)` and predicts what the model predicts; PyTorch's weights
load back. Runs where PyTorch is installed (PyPI's wheel brings the CUDA libraries, so
`python/test.sh` does not install it; docs/python.md says how it was run)."""

from __future__ import annotations

import numpy as np
import pytest

import suffice

torch = pytest.importorskip("torch")

from test_train import ROOT, rows, small_spec  # noqa: E402


class Mlp(torch.nn.Module):
    """The crate's MLP in PyTorch: `net.l{k}` Linear layers, `net.a{k}` activations
    between them, and a standardised model's statistics as buffers."""

    def __init__(self, widths, activation, standardize=False):
        super().__init__()
        self.net = torch.nn.Module()
        self.hidden = len(widths) - 2
        for k, (i, o) in enumerate(zip(widths[:-1], widths[1:])):
            setattr(self.net, f"l{k}", torch.nn.Linear(i, o))
            if k < self.hidden:
                act = torch.nn.PReLU(o) if activation == "prelu" else torch.nn.Tanh()
                setattr(self.net, f"a{k}", act)
        self.standardize = standardize
        if standardize:
            for part, n in (("input", widths[0]), ("target", widths[-1])):
                for stat in ("mean", "scale"):
                    self.register_buffer(f"standardize_{part}_{stat}", torch.zeros(n))

    def forward(self, x):
        if self.standardize:
            x = (x - self.standardize_input_mean) / self.standardize_input_scale
        for k in range(self.hidden + 1):
            x = getattr(self.net, f"l{k}")(x)
            if k < self.hidden:
                x = getattr(self.net, f"a{k}")(x)
        if self.standardize:
            x = self.standardize_target_mean + self.standardize_target_scale * x
        return x


def as_torch(weights):
    """`state_dict`'s arrays as the tensors `load_state_dict` takes (buffers' dots as `_`)."""
    return {
        (k.replace(".", "_") if k.startswith("standardize.") else k): torch.from_numpy(v)
        for k, v in weights.items()
    }


@pytest.mark.parametrize("activation,standardize", [("prelu", False), ("tanh", True)])
def test_the_same_mlp_in_pytorch_predicts_the_same_numbers(tmp_path, activation, standardize):
    spec = small_spec(tmp_path, 30)
    extra = "\nstandardize = true" if standardize else ""
    spec.write_text(spec.read_text().replace('activation = "prelu"', f'activation = "{activation}"{extra}'))
    model = suffice.train(spec, out=tmp_path / "out").model
    net = Mlp([3, 32, 32, 2], activation, standardize)
    net.load_state_dict(as_torch(model.state_dict(torch_names=True)))  # strict: every name
    s, a, _ = rows(ROOT / "constraints" / "data" / "small.csv")
    x = torch.from_numpy(np.concatenate([s, a], axis=1).astype(np.float32))
    with torch.no_grad():
        ours, theirs = model.predict(s, a), net(x).numpy()
    np.testing.assert_allclose(theirs, ours, rtol=1e-5, atol=1e-6)
    # And back: PyTorch's weights, changed there, load into the model by PyTorch's names.
    with torch.no_grad():
        net.net.l0.weight.mul_(0.5)
        if activation == "prelu":
            net.net.a0.weight.fill_(0.3)
        theirs = net(x).numpy()
    back = {k: v.numpy() for k, v in net.state_dict().items() if not k.startswith("standardize_")}
    if standardize:
        back.update({k: v for k, v in model.state_dict().items() if k.startswith("standardize.")})
    model.load_state_dict(back)
    np.testing.assert_allclose(model.predict(s, a), theirs, rtol=1e-5, atol=1e-6)
