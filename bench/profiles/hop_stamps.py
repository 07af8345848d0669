#!/usr/bin/env python3
"""Splits the pipeline's per-hop time into its steps, from the stamps that
hop_stamps.patch makes each stage write. Profiling only, never committed
into the sources (a branch and the stamps in the hot path):

    git apply bench/profiles/hop_stamps.patch
    cargo build --release -p bench -p services --bin latency --bin quadctl
    mkdir -p /tmp/stamps && STAMPS=1 target/release/latency --quick --out /tmp/lat-prof
    git apply -R bench/profiles/hop_stamps.patch
    # the first three files by pid are the first (a) configuration
    python3 bench/profiles/hop_stamps.py /tmp/stamps/estimator_<pid>.txt \
        /tmp/stamps/controller_<pid>.txt /tmp/stamps/actuator_<pid>.txt

One line per cycle and stage: loop top, found (wait returned), side inputs
polled, input received, step done (before publish), published, pass done,
loaned, sent, FUTEX_WAIT entered, FUTEX_WAIT returned (ns, CLOCK_MONOTONIC).
A consumer's cycle is matched to the producer's by time: the first wake-up
after the producer's publish.
"""
import bisect
import sys


def load(path):
    return [list(map(int, line.split())) for line in open(path)]


def med(v):
    v = sorted(v)
    return v[len(v) // 2] / 1000 if v else float("nan")


def stage(name, rows):
    r = [x for x in rows if x[3] and x[4] and x[5] and x[7]]
    print(
        f"{name}: n {len(r)}  side inputs {med([x[2] - x[1] for x in r]):.2f}"
        f"  receive {med([x[3] - x[2] for x in r]):.2f}"
        f"  step {med([x[4] - x[3] for x in r]):.2f}"
        f"  loan {med([x[7] - x[4] for x in r]):.2f}"
        f"  write+send {med([x[8] - x[7] for x in r]):.2f}"
        f"  ring {med([x[5] - x[8] for x in r]):.2f} µs"
    )


def hop(producer, consumer, label):
    found = [y[1] for y in consumer]
    tail, kernel, back = [], [], []
    for i, x in enumerate(producer[:-1]):
        if not x[5]:
            continue
        j = bisect.bisect_left(found, x[5])
        if j >= len(consumer):
            break
        y, nxt = consumer[j], producer[i + 1]
        if y[1] - x[5] > 200_000 or not y[10] or not nxt[9] or nxt[9] > y[10]:
            continue
        tail.append(nxt[9] - x[5])
        kernel.append(y[10] - nxt[9])
        back.append(y[1] - y[10])
    print(
        f"{label}: n {len(tail)}  producer publish → its FUTEX_WAIT {med(tail):.2f}"
        f"  → consumer's FUTEX_WAIT returns {med(kernel):.2f}"
        f"  → back in the runner {med(back):.2f} µs"
    )


est, ctl, act = (load(p) for p in sys.argv[1:4])
for name, rows in (("estimator", est), ("controller", ctl), ("actuator", act)):
    stage(name, rows)
hop(est, ctl, "estimator → controller")
hop(ctl, act, "controller → actuator")
