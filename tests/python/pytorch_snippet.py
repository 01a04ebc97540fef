"""Checks docs/usage/train.md's PyTorch loading snippet against a real checkpoint, without torch.

A CPU torch wheel is too heavy for CI, so this reads the snippet from docs/usage/train.md and checks
what torch would check: the snippet imports torch, the state dict it builds with its own
expression (evaluated as written, on the file loaded by safetensors' numpy reader) has
exactly the keys and shapes of its `nn.Sequential` (strict `load_state_dict`), and the
forward pass of those tensors (x @ W.T + b, ReLU as written) is printed as JSON for the
caller to compare with the learner's own Q-values.

The block checked is the one whose network ends in the head named: `q` (a plain
`nn.Sequential`) or `dueling` (one followed by the `Dueling()` combine step, whose forward
must read as the learner computes it: Q = V + A - mean(A)).

usage: python3 pytorch_snippet.py docs/usage/train.md FILE.safetensors OBS_JSON q|dueling
"""

import json
import re
import sys

import numpy as np
from safetensors.numpy import load_file


def fail(msg):
    print(msg, file=sys.stderr)
    sys.exit(1)


DUELING_FORWARD = "return x[:, :1] + x[:, 1:] - x[:, 1:].mean(dim=1, keepdim=True)"


def snippet(readme, head):
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    found = [
        b for b in blocks if "safetensors.torch" in b and (("Dueling()" in b) == (head == "dueling"))
    ]
    if len(found) != 1:
        fail(f"expected one python block using safetensors.torch for the {head} head, found {len(found)}")
    return found[0]


def modules(code):
    """The modules of the snippet's nn.Sequential, in order."""
    m = re.search(r"torch\.nn\.Sequential\((.*?)\)\s*\n", code, re.S)
    if not m:
        fail("no torch.nn.Sequential(...) in the snippet")
    mods = []
    for name, args in re.findall(r"(torch\.nn\.Linear|torch\.nn\.ReLU|Dueling)\(([^)]*)\)", m.group(1)):
        if name == "torch.nn.Linear":
            fan_in, fan_out = (int(a) for a in args.split(","))
            mods.append(("Linear", fan_in, fan_out))
        elif name == "Dueling":
            mods.append(("Dueling",))
        else:
            mods.append(("ReLU",))
    return mods


def main():
    readme_path, weights_path, obs_json, head = sys.argv[1:5]
    code = snippet(open(readme_path, encoding="utf-8").read(), head)
    lines = [l.strip() for l in code.splitlines()]
    needs = ["import torch", "from safetensors.torch import load_file"]
    if head == "dueling":
        needs += ["class Dueling(torch.nn.Module):", DUELING_FORWARD]
    for need in needs:
        if need not in lines:
            fail(f"the snippet lacks the line `{need}`")
    call = re.search(r"net\.load_state_dict\((.*)\)\s*$", code, re.M)
    if not call:
        fail("no net.load_state_dict(...) in the snippet")
    sd = load_file(weights_path)
    state = eval(call.group(1), {}, {"sd": sd})
    mods = modules(code)
    want = {}
    for i, mod in enumerate(mods):
        if mod[0] == "Linear":
            want[f"{i}.weight"] = (mod[2], mod[1])
            want[f"{i}.bias"] = (mod[2],)
    got = {k: tuple(v.shape) for k, v in state.items()}
    if got != want:
        fail(f"load_state_dict(strict=True) would refuse: keys/shapes {got} != {want}")
    x = np.array(json.loads(obs_json), dtype=np.float32)
    for i, mod in enumerate(mods):
        if mod[0] == "Linear":
            x = x @ state[f"{i}.weight"].T + state[f"{i}.bias"]
        elif mod[0] == "Dueling":
            x = x[:, :1] + x[:, 1:] - x[:, 1:].mean(axis=1, keepdims=True)
        else:
            x = np.maximum(x, 0)
    print(json.dumps(x.tolist()))


main()
