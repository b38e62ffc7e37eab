"""The transformer block of `destine bench block`, timed in PyTorch.

Pre-norm self-attention and a ReLU FFN, [B, L, C] in and out, no dropout;
a training step is forward, mean squared error to a fixed target, backward
and an AdamW update (lr 5e-4, weight decay 1e-4). Prints one JSON line:
median milliseconds of the forward pass without gradients and of the step.

usage: python bench/torch_block.py BATCH SEQ DIM HEADS FFN RUNS THREADS
"""
import json
import statistics
import sys
import time

import torch


def median_ms(runs, f):
    f()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main():
    batch, seq, dim, heads, ffn, runs, threads = map(int, sys.argv[1:8])
    torch.set_num_threads(threads)
    torch.manual_seed(7)
    block = torch.nn.TransformerEncoderLayer(
        dim, heads, ffn, dropout=0.0, batch_first=True, norm_first=True
    )
    x = torch.randn(batch, seq, dim)
    target = torch.randn(batch, seq, dim)
    opt = torch.optim.AdamW(block.parameters(), lr=5e-4, weight_decay=1e-4)

    def forward():
        with torch.no_grad():
            block(x)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = (block(x) - target).pow(2).mean()
        loss.backward()
        opt.step()

    block.eval()
    fwd = median_ms(runs, forward)
    block.train()
    train = median_ms(runs, step)
    print(json.dumps({
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "forward_ms": fwd,
        "train_step_ms": train,
    }))


if __name__ == "__main__":
    main()
