"""The recurrent network of src/cpu/gru.rs in torch.nn, float64: the reference
that tests/gru.rs compares the CPU twin with.

Usage: python gru_torch_check.py FILE

FILE is JSON: "sizes" (obs, h1, h2, out), "batch" B, "steps" T, "params"
(each tensor by its state_dict name: "shape" and row-major "values"), and
row-major "h0" [B][h2], "obs" [B][T][obs], "starts" [B][T] (1: the episode
starts at step t) and "cotangents" [B][T][out]. The network runs one step at
a time through the real nn.GRU, its hidden state multiplied by 1 - start
before each step as CleanRL's ppo_atari_lstm does; L = sum(cotangents * out)
is backpropagated. Prints JSON: "out" [B][T][out] row-major and "grad", every
parameter's gradient by name, row-major.
"""

import json
import sys
from pathlib import Path

import torch
from torch import nn


class Recurrent(nn.Module):
    def __init__(self, obs, h1, h2, out):
        super().__init__()
        self.encoder = nn.Linear(obs, h1)
        self.gru = nn.GRU(h1, h2)
        self.head = nn.Linear(h2, out)


def main(path):
    case = json.loads(Path(path).read_text())
    s = case["sizes"]
    b, t = case["batch"], case["steps"]
    f64 = torch.float64
    net = Recurrent(s["obs"], s["h1"], s["h2"], s["out"]).to(f64)
    state = {
        name: torch.tensor(p["values"], dtype=f64).reshape(p["shape"])
        for name, p in case["params"].items()
    }
    net.load_state_dict(state, strict=True)

    obs = torch.tensor(case["obs"], dtype=f64).reshape(b, t, s["obs"])
    starts = torch.tensor(case["starts"], dtype=f64).reshape(b, t)
    cot = torch.tensor(case["cotangents"], dtype=f64).reshape(b, t, s["out"])
    h = torch.tensor(case["h0"], dtype=f64).reshape(b, s["h2"])
    outs = []
    for step in range(t):
        x = torch.relu(net.encoder(obs[:, step]))
        keep = (1.0 - starts[:, step]).unsqueeze(1)
        _, h_n = net.gru(x.unsqueeze(0), (h * keep).unsqueeze(0))
        h = h_n[0]
        outs.append(net.head(h))
    out = torch.stack(outs, dim=1)
    (cot * out).sum().backward()

    json.dump(
        {
            "out": out.detach().flatten().tolist(),
            "grad": {name: p.grad.flatten().tolist() for name, p in net.named_parameters()},
        },
        sys.stdout,
    )


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(sys.argv[1])
