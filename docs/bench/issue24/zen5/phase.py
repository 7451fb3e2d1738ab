"""Where a two-thread training step spends each thread's time, from `perf script`.

    perf record --call-graph dwarf,16384 -o p.data \
        target/release/deps/throughput-<hash> --profile train4096
    perf script -i p.data -F comm,tid,time,ip,sym > p.txt
    python3 docs/bench/issue24/zen5/phase.py p.txt

Prints the main thread's samples by phase, the share of `kernels::pair`'s helper
samples spent idle (spinning in `Helper::serve`), and what the main thread was doing
at the sample nearest in time to each idle one.
"""
import bisect
import collections
import sys


def read(path):
    samples, cur = [], None
    for line in open(path):
        if line.strip() and not line.startswith("\t"):
            parts = line.split()
            cur = (parts[0], float(parts[2].rstrip(":")), [])
            samples.append(cur)
        elif line.strip() and cur is not None:
            frame = line.strip().split(" ", 1)
            cur[2].append(frame[1] if len(frame) > 1 else "")
    return samples


def main_phase(stack):
    leaf, s = (stack[0] if stack else ""), " ".join(stack)
    if "PrimalDual" not in s:
        return "outside the step"
    if "pair::pair" in leaf or "pair_on" in leaf:
        return "waiting for the helper"
    if "Backward" in s and "cpu_fwd" in s:
        return "fused backward"
    if "Forward" in s and "cpu_fwd" in s:
        return "fused forward"
    if "Batch::gather" in s or "::draw" in s:
        return "drawing the batch"
    if "adam" in s or "optim" in s:
        return "optimizer"
    if "backprop" in s:
        return "candle's autograd, outside the fused op"
    if "evaluate" in s:
        return "loss"
    return "other"


def share(counter, total):
    return {k: round(100 * v / total, 1) for k, v in counter.most_common()}


def run(path):
    samples = read(path)
    main = [(t, main_phase(st)) for c, t, st in samples if not c.startswith("suffice-pair")]
    helper = [(t, bool(st) and "Helper::serve" in st[0])
              for c, t, st in samples if c.startswith("suffice-pair")]
    if not main or not helper:
        sys.exit("no samples of both threads: was it run on two threads?")
    print("main thread, % of its samples:", share(collections.Counter(p for _, p in main), len(main)))
    idle = [t for t, is_idle in helper if is_idle]
    print(f"helper idle: {100 * len(idle) / len(helper):.1f} % of its samples")
    times = [t for t, _ in main]
    during = collections.Counter()
    for t in idle:
        i = bisect.bisect_left(times, t)
        j = min((k for k in (i - 1, i) if 0 <= k < len(times)), key=lambda k: abs(times[k] - t))
        during[main[j][1]] += 1
    print("main thread's phase while the helper idled, % of the helper's samples:",
          share(during, len(helper)))


if __name__ == "__main__":
    run(sys.argv[1])
