"""Pool the per-task lines of several `maml_heldout` logs (one per held-out seed) and print the
SPEC §8 statistics over all tasks: how many reached max abs error <= 3 mm, the median and 90th
percentile of "updates to 3 mm" (not reached counts as infinite), and the twin-transfer error.

    python3 bench/maml_heldout_pool.py bench/results/maml-heldout/*.log
"""

from __future__ import annotations

import math
import re
import signal
import statistics
import sys

LINE = re.compile(
    r"held-out (maml|random)\s+\d+ .*to3mm (?:Some\((\d+)\)|None) final ([\d.]+) twin ([\d.]+)"
    r"(?: at10 ([\d.]+|NaN))?"
)


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[int(round((len(v) - 1) * q))]


def main(paths: list[str]) -> None:
    to3: dict[str, list[float]] = {"maml": [], "random": []}
    twin: dict[str, list[float]] = {"maml": [], "random": []}
    at10: dict[str, list[float]] = {"maml": [], "random": []}
    for path in paths:
        with open(path, encoding="utf-8") as f:
            for line in f:
                m = LINE.match(line)
                if m:
                    to3[m.group(1)].append(float(m.group(2)) if m.group(2) else math.inf)
                    twin[m.group(1)].append(float(m.group(4)))
                    if m.group(5):
                        at10[m.group(1)].append(float(m.group(5)))
    for init in ("maml", "random"):
        v = to3[init]
        if not v:
            continue
        reached = sum(math.isfinite(x) for x in v)
        within = {n: sum(x <= n for x in v) for n in (10, 20, 100)}
        e10 = (
            f"; max abs error after 10 updates median {statistics.median(at10[init]):.2f} mm"
            if at10[init]
            else ""
        )
        print(
            f"{init}: {len(v)} tasks, reached 3 mm {reached} (within 10 / 20 / 100 updates: "
            f"{within[10]} / {within[20]} / {within[100]} = {100 * within[100] / len(v):.0f} %); "
            f"updates to 3 mm median {statistics.median(v)} p90 {pct(v, 0.9)}{e10}; on the twin "
            f"median {statistics.median(twin[init]):.2f} p90 {pct(twin[init], 0.9):.2f} mm"
        )
    if to3["maml"] and to3["random"]:
        m, r = statistics.median(to3["maml"]), statistics.median(to3["random"])
        print(f"ratio of medians random / maml: {r / m:.2f}" if math.isfinite(m) else "")


if __name__ == "__main__":
    # Output piped into `head` closes early: exit quietly as other command-line tools do.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    main(sys.argv[1:])
