#!/usr/bin/env python3
"""Closed-loop records of an SEA force unit made without bws: the textbook model, a controller
of the kind a commissioning engineer has at hand, and the CSV `bws identify --csv` reads
(t_s,r_n,y_n,u_v). Standard library only.

The unit (the paper's winch, gear and spring, any motor):
    motor      w'' + a1 w' + a0 w = b0 u        (u: command, V; w: motor speed, rad/s)
    winch      th' = w                           (motor angle, rad)
    force      F = Ks * (r / Kg) * th            (harness held still: the spring's stretch)
integrated by fourth-order Runge-Kutta, 10 steps per 1 ms period, the command held over the
period (a drive's zero-order hold). The force is measured at the start of each period with
Gaussian noise; the controller computes the command from that measurement and it is applied
at once (or `--delay` periods later).

Kinds of record:
    prbs    P control (0.05 V/N) holding 20 N with a 0.3 Hz, 2 N sine on the reference and a
            +-0.5 V maximal-length PRBS added to the command (a classic closed-loop
            excitation).
    steps   PID (parallel, filtered derivative, bws's default gains) on reference steps
            between 20 and 35 N every 1.5 s.
    chirp   the 2-DOF controller u = C1 r - C2 y of `bws design --json` (its discrete C1 and
            C2, given with --twodof FILE), the reference a 0.2-15 Hz chirp of +-15 N around
            100 N over the record.

    python3 closed_loop_record.py --kind prbs --b0 52000 --a1 31 --a0 610 --seed 1 --out run.csv
"""

import argparse
import json
import math
import random

KS, R_WINCH, KG = 460.0, 0.02, 3.5
K = KS * R_WINCH / KG  # N per motor radian
DT = 1e-3


def lfsr(bits=11, taps=(11, 9)):
    """Maximal-length sequence of +-1, one value per call (x^11 + x^9 + 1)."""
    state = (1 << bits) - 1
    while True:
        bit = ((state >> (taps[0] - 1)) ^ (state >> (taps[1] - 1))) & 1
        state = ((state << 1) | bit) & ((1 << bits) - 1)
        yield 1.0 if bit else -1.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kind", choices=["prbs", "steps", "chirp"], required=True)
    ap.add_argument("--b0", type=float, required=True)
    ap.add_argument("--a1", type=float, required=True)
    ap.add_argument("--a0", type=float, required=True)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--noise", type=float, default=0.05, help="sensor noise, N (std)")
    ap.add_argument("--delay", type=int, default=0, help="periods before a command applies")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--twodof", help="`bws design --json` output (for --kind chirp)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    rng = random.Random(a.seed)

    def deriv(x, u):
        w, dw, th = x
        return (dw, a.b0 * u - a.a1 * dw - a.a0 * w, w)

    f0 = {"prbs": 20.0, "steps": 20.0, "chirp": 100.0}[a.kind]
    x = [0.0, 0.0, f0 / K]  # at rest, the cable holding the starting force
    n = int(round(a.seconds / DT))
    prbs = lfsr()
    # PID state (parallel form, derivative filtered at 1000 rad/s, backward Euler)
    kp, ki, kd, nd = 0.08, 5e-6, 9.1e-3, 1000.0
    integ, dfilt, e_prev = 0.0, 0.0, 0.0
    if a.kind == "chirp":
        d = json.load(open(a.twodof))["discrete"]
        c1, c2 = d["c1"], d["c2"]
        den, n1, n2 = c1["den"], c1["num"], c2["num"]
        assert den == c2["den"], "C1 and C2 share their denominator"
        hist_r, hist_y, hist_u = [f0] * len(n1), [f0] * len(n2), [0.0] * len(den)
        # the controller at rest at f0: its output that holds the force still is 0
    pending = [0.0] * a.delay
    rows = []
    for i in range(n):
        t = i * DT
        y = KS * R_WINCH / KG * x[2] + rng.gauss(0.0, a.noise)
        if a.kind == "prbs":
            r = 20.0 + 2.0 * math.sin(2 * math.pi * 0.3 * t)
            u = 0.05 * (r - y) + 0.5 * next(prbs)
        elif a.kind == "steps":
            r = 20.0 if int(t / 1.5) % 2 == 0 else 35.0
            e = r - y
            integ += ki * e * DT
            dfilt = (dfilt + kd * nd * (e - e_prev)) / (1.0 + nd * DT)
            e_prev = e
            u = kp * e + integ + dfilt
        else:
            # chirp from 0.2 to 15 Hz over the record, phase the integral of the frequency
            f_lo, f_hi = 0.2, 15.0
            phase = 2 * math.pi * (f_lo * t + (f_hi - f_lo) * t * t / (2 * a.seconds))
            r = 100.0 + 15.0 * math.sin(phase)
            hist_r = [r] + hist_r[:-1]
            hist_y = [y] + hist_y[:-1]
            acc = sum(b * v for b, v in zip(n1, hist_r)) - sum(b * v for b, v in zip(n2, hist_y))
            acc -= sum(den[j] * hist_u[j - 1] for j in range(1, len(den)))
            u = acc / den[0]
        u = max(-10.0, min(10.0, u))
        if a.kind == "chirp":
            hist_u = [u] + hist_u[:-1]
        rows.append((t, r, y, u))
        pending.append(u)
        applied = pending.pop(0)
        h = DT / 10
        for _ in range(10):
            k1 = deriv(x, applied)
            k2 = deriv([x[j] + 0.5 * h * k1[j] for j in range(3)], applied)
            k3 = deriv([x[j] + 0.5 * h * k2[j] for j in range(3)], applied)
            k4 = deriv([x[j] + h * k3[j] for j in range(3)], applied)
            x = [x[j] + h / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]) for j in range(3)]
    with open(a.out, "w") as fh:
        fh.write("t_s,r_n,y_n,u_v\n")
        for t, r, y, u in rows:
            fh.write(f"{t:.6f},{r:.9g},{y:.9g},{u:.9g}\n")


if __name__ == "__main__":
    main()
