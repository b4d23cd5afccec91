#!/usr/bin/env python3
"""Percentiles of a cyclictest histogram (`cyclictest -q -h N`, one column per thread, summed):
prints JSON {total, p50, p99, p999, max, over_3ms} in µs. `max` is null when samples overflowed
the histogram (the exact maximum is then unknown); overflowed samples count as over 3 ms."""
import json
import sys


def read(path):
    counts, overflow = {}, 0
    for line in open(path):
        if line.startswith("#"):
            if "Histogram Overflows" in line:
                overflow = sum(int(x) for x in line.split(":")[1].split())
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            counts[int(parts[0])] = sum(int(x) for x in parts[1:])
    return counts, overflow


def summary(path):
    counts, overflow = read(path)
    total = sum(counts.values()) + overflow

    def pct(q):
        need, acc = q * total, 0
        for us in sorted(counts):
            acc += counts[us]
            if acc >= need:
                return float(us)
        return None

    top = max((us for us, c in counts.items() if c), default=0)
    return {
        "total": total,
        "p50": pct(0.5),
        "p99": pct(0.99),
        "p999": pct(0.999),
        "max": None if overflow else float(top),
        "over_3ms": sum(c for us, c in counts.items() if us > 3000) + overflow,
    }


if __name__ == "__main__":
    print(json.dumps(summary(sys.argv[1])))
