"""Eq. 5 from NumPy arrays of MuJoCo transitions, its weights in PyTorch, SqpPolicy in a closed loop (needs torch, gymnasium[mujoco])."""
import tempfile, gymnasium as gym, numpy as np, torch, suffice
env, rng = gym.make("InvertedPendulum-v5"), np.random.default_rng(0)
obs, S, A, F = env.reset(seed=0)[0], [], [], []
for _ in range(20000):  # random forces on the cart: (observation, force) -> change of the observation
    u = rng.uniform(-3, 3, 1)
    nxt, _, term, trunc, _ = env.step(u.astype(np.float32))
    S.append(obs), A.append(u), F.append(nxt - obs)
    obs = env.reset()[0] if term or trunc else nxt
S, A, F = map(np.array, (S, A, F))
big, small = ({"kind": k, "block": "target", "delta": 0.05} for k in ("norm_at_least", "norm_below"))
spec = {"name": "quickstart", "data": {"kind": "given", "held_out": 0.1}, "model": {"hidden": [64, 64], "activation": "tanh"},
        "problem": {"objective": {"function": {"kind": "normalized_error"}, "region": big},  # Eq. 5
                    "constraints": [{"name": "small", "function": {"kind": "error_norm"}, "region": small, "epsilon": 0.002}]},
        "solver": {"primal": {"kind": "adam", "lr": 2e-3}, "batch_size": 256, "steps": 4000}, "outputs": {"plot": False}}
model = suffice.train(spec, out=tempfile.mkdtemp(), state=S, action=A, target=F).model
net = torch.nn.Sequential(torch.nn.Linear(5, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, 4))
w = model.state_dict()
net.load_state_dict({f"{2 * k}.{p}": torch.from_numpy(w[f"net.l{k}.{p}"]) for k in range(3) for p in ("weight", "bias")})
with torch.no_grad():
    gap = np.abs(net(torch.from_numpy(np.hstack([S, A]).astype(np.float32))).numpy() - model.predict(S, A)).max()
print(f"PyTorch predicts the model's numbers: largest difference {gap:.1e}")
ctrl = suffice.SqpPolicy(model, 10, [-3.0], [3.0], reference=[0.0] * 4, state_weight=[0.1, 10.0, 0.01, 0.1],
                         action_weight=[0.01], final_weight=[1.0, 100.0, 0.1, 1.0], increment=True)
obs = env.reset(seed=100)[0]
for held in range(1, 1001):
    obs, _, term, trunc, _ = env.step(np.array(ctrl.decide([float(x) for x in obs])["action"], dtype=np.float32))
    if term or trunc:
        break
print(f"SqpPolicy: the episode lasted {held} of 1000 steps")
