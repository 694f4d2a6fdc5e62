"""The completion network in PyTorch, built from relpose's own model spec, for timing.

`cargo bench --bench train` writes the spec (the `ModelSpec` JSON: layers, inputs, outputs),
the network's parameters, one batch of inputs and targets, and candle's output on them; this
script builds the same network from that one description, checks that its forward pass gives
candle's output on the same parameters, then times a training step on the CPU: forward, the
L1 loss, backward and an Adam update (lr 2e-4, betas 0.5 / 0.999, as relpose's trainer).
It prints one JSON line, which the bench reads.

    python torch_net.py DIR [--threads 2] [--runs 5]

DIR holds spec.json, params.safetensors, batch.safetensors (inputs by name, `target`,
`candle_output`).
"""

import argparse
import json
import os
import sys
import time


def conv_circular(torch, x, w, stride, padding):
    """k x k convolution: the width wraps around, the height is zero-padded."""
    F = torch.nn.functional
    if padding:
        x = F.pad(x, (padding, padding, 0, 0), mode="circular")
    return F.conv2d(x, w, stride=stride, padding=(padding, 0))


def conv_transpose_circular(torch, x, w, stride, padding):
    """Transposed convolution with an output exactly `stride` times the input: rows beyond the
    padding are cropped, columns beyond it wrap around (full column c lands on
    (c - padding) mod width)."""
    F = torch.nn.functional
    full = F.conv_transpose2d(x, w, stride=stride, padding=(padding, 0))
    w_out = x.shape[3] * stride
    out = full[..., padding : padding + w_out]
    right = full.shape[3] - padding - w_out
    if right > 0:
        out = torch.cat([out[..., :right] + full[..., padding + w_out :], out[..., right:]], 3)
    if padding > 0:
        out = torch.cat([out[..., : w_out - padding], out[..., w_out - padding :] + full[..., :padding]], 3)
    return out


def forward(torch, spec, params, inputs):
    F = torch.nn.functional
    groups = spec["config"]["groups"]
    tensors = dict(inputs)
    for layer in spec["layers"]:
        parts = [tensors[i] for i in layer["inputs"]]
        x = parts[0] if len(parts) == 1 else torch.cat(parts, 1)
        w = params[layer["weights"] + ".weight"]
        kind = layer["kind"]
        if kind == "head":
            y = F.conv2d(x, w, params[layer["weights"] + ".bias"])
            tensors[layer["name"]] = torch.tanh(y) if layer["tanh"] else y
            continue
        if kind == "conv":
            y = conv_circular(torch, x, w, layer["stride"], layer["padding"])
        elif kind == "conv_transpose":
            y = conv_transpose_circular(torch, x, w, layer["stride"], layer["padding"])
        else:
            raise SystemExit(f"torch_net.py: unknown layer kind {kind}")
        y = F.group_norm(
            y, groups, params[layer["weights"] + ".gamma"], params[layer["weights"] + ".beta"], eps=1e-5
        )
        tensors[layer["name"]] = F.leaky_relu(y, 0.1)
    return torch.cat([tensors[o] for o in spec["outputs"]], 1)


def median(v):
    v = sorted(v)
    return v[len(v) // 2]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    import torch
    from safetensors.torch import load_file

    torch.set_num_threads(args.threads)
    with open(os.path.join(args.dir, "spec.json")) as f:
        spec = json.load(f)
    params = {k: v.float().contiguous() for k, v in load_file(os.path.join(args.dir, "params.safetensors")).items()}
    batch = load_file(os.path.join(args.dir, "batch.safetensors"))
    inputs = {name: batch[name] for name, _ in spec["inputs"]}
    target, reference = batch["target"], batch["candle_output"]

    with torch.no_grad():
        out = forward(torch, spec, params, inputs)
    if out.shape != reference.shape:
        raise SystemExit(f"torch_net.py: output {tuple(out.shape)}, candle's {tuple(reference.shape)}")
    max_diff = (out - reference).abs().max().item()

    for p in params.values():
        p.requires_grad_(True)
    opt = torch.optim.Adam(list(params.values()), lr=2e-4, betas=(0.5, 0.999), eps=1e-8)

    def step():
        t0 = time.perf_counter()
        y = forward(torch, spec, params, inputs)
        t1 = time.perf_counter()
        loss = (y - target).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        return (t1 - t0, t2 - t1, t3 - t2)

    def forward_only():
        t0 = time.perf_counter()
        with torch.no_grad():
            forward(torch, spec, params, {k: v[:1] for k, v in inputs.items()})
        return time.perf_counter() - t0

    step()
    runs = [step() for _ in range(args.runs)]
    runs.sort(key=sum)
    f, b, a = runs[len(runs) // 2]
    forward_only()
    inference = median([forward_only() for _ in range(args.runs)])
    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "threads": torch.get_num_threads(),
                "max_abs_diff": max_diff,
                "forward_s": f,
                "backward_s": b,
                "adam_s": a,
                "step_s": f + b + a,
                "inference_one_s": inference,
            }
        )
    )


if __name__ == "__main__":
    sys.exit(main())
