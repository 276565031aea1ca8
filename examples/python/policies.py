"""MC-Dropout policies for the examples: a torch network and a numpy stand-in.

Both map the 28 driving features to ``[steer, throttle]`` and return, with
each action, ``samples`` draws of the output under fresh dropout masks, which
is what UAIL's gate scores. ``reset(seed)`` reseeds the masks, so a
collection is reproducible episode by episode.
"""

from __future__ import annotations

import numpy as np


def stack(datasets):
    """Features and labels of every episode of the loaded datasets."""
    obs = [e["observations"] for d in datasets for e in d["episodes"]]
    labels = [e["labels"] for d in datasets for e in d["episodes"]]
    return np.concatenate(obs).astype(np.float32), np.concatenate(labels).astype(np.float32)


class NumpyDropoutPolicy:
    """Ridge regression on dropout-perturbed features (MC-Dropout on the input
    layer of a linear model): small, picklable, no torch needed."""

    def __init__(self, p: float = 0.2, samples: int = 20, ridge: float = 1e-2, seed: int = 0):
        self.p, self.n, self.ridge = p, samples, ridge
        self.rng = np.random.default_rng(seed)
        self.w = None

    def fit(self, obs: np.ndarray, labels: np.ndarray, seed: int = 0) -> "NumpyDropoutPolicy":
        rng = np.random.default_rng(seed)
        reps = 4
        x = np.repeat(obs, reps, axis=0)
        mask = (rng.random(x.shape) >= self.p) / (1.0 - self.p)
        x = np.hstack([x * mask, np.ones((len(x), 1))])
        y = np.repeat(labels, reps, axis=0)
        a = x.T @ x + self.ridge * len(x) * np.eye(x.shape[1])
        self.w = np.linalg.solve(a, x.T @ y).astype(np.float32)
        return self

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs):
        x = np.append(np.asarray(obs, np.float32), 1.0).astype(np.float32)
        action = np.clip(x @ self.w, -1, 1).astype(np.float32)
        mask = (self.rng.random((self.n, x.size)) >= self.p) / (1.0 - self.p)
        mask[:, -1] = 1.0
        samples = np.clip((x * mask).astype(np.float32) @ self.w, -1, 1).astype(np.float32)
        return action, samples


class TorchDropoutPolicy:
    """A torch MLP with dropout (MC-Dropout): the mean action with dropout
    off, ``samples`` forward passes with dropout on."""

    def __init__(self, features: int = 28, hidden: int = 128, p: float = 0.2, samples: int = 20):
        import torch
        from torch import nn

        self.torch = torch
        self.n = samples
        self.net = nn.Sequential(
            nn.Linear(features, hidden), nn.ReLU(), nn.Dropout(p),
            nn.Linear(hidden, hidden), nn.ReLU(), nn.Dropout(p),
            nn.Linear(hidden, 2), nn.Tanh(),
        )
        self.generator = torch.Generator().manual_seed(0)

    def fit(self, obs, labels, epochs: int = 30, seed: int = 0, batch: int = 256):
        torch = self.torch
        torch.manual_seed(seed)
        x, y = torch.from_numpy(obs), torch.from_numpy(labels)
        opt = torch.optim.Adam(self.net.parameters(), lr=1e-3)
        self.net.train()
        for _ in range(epochs):
            perm = torch.randperm(len(x))
            for i in range(0, len(x), batch):
                idx = perm[i : i + batch]
                loss = torch.nn.functional.mse_loss(self.net(x[idx]), y[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
        return self

    def reset(self, seed: int) -> None:
        self.torch.manual_seed(seed)

    def __call__(self, obs):
        torch = self.torch
        x = torch.from_numpy(np.asarray(obs, np.float32)).unsqueeze(0)
        with torch.no_grad():
            self.net.eval()
            action = self.net(x)[0].numpy()
            self.net.train()  # dropout on: Monte-Carlo samples
            samples = self.net(x.repeat(self.n, 1)).numpy()
        return action.astype(np.float32), samples.astype(np.float32)


def uail_threshold(policy, datasets, rate: float, window: int = 5) -> float:
    """UAIL's η for a target expert share ``rate``: the (1 - rate) quantile of
    the windowed paper score along the recorded episodes."""
    import uail

    score = uail.scores.PaperScore()
    sums = []
    for d in datasets:
        for e in d["episodes"]:
            policy.reset(int(e["seed"]))
            w = uail.scores.WindowedSum(window)
            previous = None
            for obs in e["observations"]:
                _, s = policy(obs)
                sums.append(w.push(score.score(s, previous)))
                previous = s
    return float(np.quantile(sums, 1.0 - rate))
