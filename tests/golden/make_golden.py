#!/usr/bin/python3
"""Writes tests/golden/nn_golden.bin: PyTorch reference values for model/nn.

Run with Debian's python3-torch:  /usr/bin/python3 tests/golden/make_golden.py
Only needed to regenerate the file; test_nn_golden.c reads it without torch.

The references are computed in float64 from float32 inputs and stored as
float32, so the file holds the exact answer to float32 precision and the C
test measures only its own rounding.

File format (all little-endian):
    magic    8 bytes  b"PNBGOLD\\0"
    version  u32      1
    count    u32      number of records
    count records, each:
        name_len u32, name (name_len bytes of ASCII, no NUL),
        ndim u32, dims ndim x u32, data prod(dims) x float32 (row-major)

Record names are "<case>.<tensor>".  Conv cases (conv_*, convT_*) hold
x, w, b, g (the upstream gradient), y, dx, dw, db and dil (shape (1,), the
dilation); x is (B, C_in, T), w (OC, C, K).  Loss and Adam cases are
described where they are made.
"""
import os
import struct
import sys
import warnings

import numpy as np
import torch
import torch.nn.functional as F

# Even kernels make torch warn that padding="same" copies the input: harmless.
warnings.filterwarnings("ignore", message="Using padding=.same.")

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "nn_golden.bin")
rng = np.random.default_rng(20240601)
records = []


def rand(*shape):
    """Uniform [-1, 1) float32 values, returned as a float64 leaf tensor."""
    a = rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
    return torch.tensor(a, dtype=torch.float64, requires_grad=True)


def add(name, t):
    a = t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)
    records.append((name, np.ascontiguousarray(a, dtype=np.float32)))


def conv_case(name, B, C, T, OC, K, d):
    x, w, b = rand(B, C, T), rand(OC, C, K), rand(OC)
    y = F.conv1d(x, w, b, padding="same", dilation=d)
    g = rand(B, OC, T).detach()
    y.backward(g)
    for k, v in (("x", x), ("w", w), ("b", b), ("g", g), ("y", y),
                 ("dx", x.grad), ("dw", w.grad), ("db", b.grad)):
        add(f"{name}.{k}", v)
    add(f"{name}.dil", [float(d)])


def convT_case(name, B, C, T, OC, K, d):
    """The tied decoder: conv_transpose1d with the conv's weight (OC, C, K),
    cropped to the conv's 'same' window, i.e. the conv's exact adjoint."""
    h, w, b = rand(B, OC, T), rand(OC, C, K), rand(C)
    left = d * (K - 1) // 2
    full = F.conv_transpose1d(h, w, None, dilation=d)  # (B, C, T + d(K-1))
    y = full[:, :, left:left + T] + b[None, :, None]
    g = rand(B, C, T).detach()
    y.backward(g)
    for k, v in (("x", h), ("w", w), ("b", b), ("g", g), ("y", y),
                 ("dx", h.grad), ("dw", w.grad), ("db", b.grad)):
        add(f"{name}.{k}", v)
    add(f"{name}.dil", [float(d)])


def main():
    # Odd kernel with dilation; even kernels, whose 'same' padding is
    # asymmetric (one more step on the right); an odd total with dilation 3.
    conv_case("conv_k5_d2", 2, 3, 13, 4, 5, 2)
    conv_case("conv_k4_d1", 2, 3, 11, 5, 4, 1)
    conv_case("conv_k4_d3", 1, 4, 16, 3, 4, 3)
    conv_case("conv_k25_d1", 2, 6, 40, 8, 25, 1)
    convT_case("convT_k5_d2", 2, 3, 13, 4, 5, 2)
    convT_case("convT_k4_d1", 2, 3, 11, 5, 4, 1)

    # relu: x, g, y, dx.
    x = rand(3, 4, 10)
    y = F.relu(x)
    g = rand(3, 4, 10).detach()
    y.backward(g)
    for k, v in (("x", x), ("g", g), ("y", y), ("dx", x.grad)):
        add(f"relu.{k}", v)

    # mse: pred, target, loss (1,) = mean squared error, dpred = d loss/d pred.
    p, t = rand(2, 5, 9), rand(2, 5, 9).detach()
    loss = F.mse_loss(p, t)
    loss.backward()
    for k, v in (("pred", p), ("target", t), ("loss", [loss.item()]),
                 ("dpred", p.grad)):
        add(f"mse.{k}", v)

    # adam: cfg (4,) = lr, beta1, beta2, eps (weight decay 0); p0 (N,);
    # grads (S, N), one row per step; p (N,) after the S steps.
    lr, b1, b2, eps, steps, n = 1e-2, 0.9, 0.999, 1e-8, 3, 12
    p0 = rand(n).detach()
    grads = rand(steps, n).detach()
    prm = p0.clone().requires_grad_(True)
    opt = torch.optim.Adam([prm], lr=lr, betas=(b1, b2), eps=eps, weight_decay=0)
    for s in range(steps):
        opt.zero_grad()
        prm.grad = grads[s].clone()
        opt.step()
    for k, v in (("cfg", [lr, b1, b2, eps]), ("p0", p0), ("grads", grads),
                 ("p", prm)):
        add(f"adam.{k}", v)

    with open(OUT, "wb") as f:
        f.write(b"PNBGOLD\0")
        f.write(struct.pack("<II", 1, len(records)))
        for name, a in records:
            nb = name.encode("ascii")
            f.write(struct.pack("<I", len(nb)))
            f.write(nb)
            f.write(struct.pack("<I", a.ndim))
            f.write(struct.pack(f"<{a.ndim}I", *a.shape))
            f.write(a.astype("<f4").tobytes())
    print(f"wrote {OUT}: {len(records)} records, {os.path.getsize(OUT)} bytes",
          file=sys.stderr)


if __name__ == "__main__":
    main()
