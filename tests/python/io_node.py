"""A second, independent I/O node for bws, written from docs/deployment.md's "I/O node protocol" alone.

It stands in for a unit's firmware: a simulated motor (the paper's G(s) = 69788 /
(s^2 + 39.2 s + 840), V to rad/s), winch and gear (0.02 m, 3.5), spring (460 N/m) and a
displacement sensor with noise, publishing a reading frame every millisecond and driving the
newest valid command frame, with the command watchdog, the clamp to the servo's range and the
fresh-command rule. Only stock eclipse-zenoh and the struct module.

    python io_node.py --unit U --listen tcp/127.0.0.1:7450 [--watchdog-ms 50]

Prints {"event":"ready",...} once it publishes, and a report on SIGTERM/SIGINT.
"""
import argparse
import json
import math
import random
import signal
import struct
import threading
import time

import zenoh

# docs/deployment.md: struct bws_io_reading (52 bytes) and struct bws_io_command (20 bytes), little-endian.
READING = struct.Struct("<BBHIQififffIII")
COMMAND = struct.Struct("<BBHIIIf")
VERSION = 1
ENCODER = 1 << 0
WATCHDOG, SENSOR, CLAMPED, HOLDING = 1 << 0, 1 << 2, 1 << 3, 1 << 4
NO_LATENCY = 0xFFFFFFFF
COUNTS_PER_REV = 4096


def after(a, b):
    """a is after b in wrapping u32 sequence arithmetic."""
    d = (a - b) & 0xFFFFFFFF
    return 0 < d < 0x80000000


class Gate:
    """The node's command watchdog and output stage (docs/deployment.md, "The node's own safety")."""

    def __init__(self, watchdog_s, hold_s, max_v, max_lag):
        self.watchdog_s, self.hold_s = watchdog_s, min(hold_s, watchdog_s)
        self.max_v, self.max_lag = max_v, max_lag
        self.output, self.clamped, self.holding = 0.0, False, False
        self.last = None  # (session, seq)
        self.last_valid = None
        self.tripped_at = None
        self.trips = self.refused = 0

    def offer(self, session, seq, answers, volts, now, reading_seq):
        lag = (reading_seq - answers) & 0xFFFFFFFF
        ok = (
            session != 0
            and math.isfinite(volts)
            and not (self.last and self.last[0] == session and not after(seq, self.last[1]))
            and lag <= self.max_lag
            and not (self.tripped_at is not None and after(self.tripped_at, answers))
        )
        if not ok:
            self.refused += 1
            return False
        self.last, self.last_valid, self.tripped_at = (session, seq), now, None
        self.holding = False
        self.output = max(-self.max_v, min(self.max_v, volts))
        self.clamped = self.output != volts
        return True

    def tick(self, now, reading_seq):
        if self.last_valid is not None and not self.holding and now - self.last_valid > self.hold_s:
            self.holding, self.output, self.clamped = True, 0.0, False
        if self.last_valid is not None and self.tripped_at is None:
            if now - self.last_valid > self.watchdog_s:
                self.tripped_at, self.output, self.clamped = reading_seq, 0.0, False
                self.trips += 1
        return self.output

    def faults(self):
        if self.tripped_at is not None:
            return WATCHDOG
        return (CLAMPED if self.clamped else 0) | (HOLDING if self.holding else 0)


class Sea:
    """Motor velocity w (rad/s) from G(s), angle, cable on a spring; the cable never pushes."""

    def __init__(self):
        self.w = self.dw = self.angle = 0.0
        self.metres_per_rad = 0.02 / 3.5
        self.spring = 460.0

    def step(self, volts, dt):
        sub = max(1, int(math.ceil(dt / 1e-4)))
        h = dt / sub
        for _ in range(sub):
            ddw = 69788.0 * volts - 39.2 * self.dw - 840.0 * self.w
            self.dw += h * ddw
            self.w += h * self.dw
            self.angle += h * self.w

    def force(self):
        return max(0.0, self.spring * self.metres_per_rad * self.angle)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--unit", default="bws1")
    p.add_argument("--listen", default="tcp/127.0.0.1:7450")
    p.add_argument("--watchdog-ms", type=float, default=200.0)
    p.add_argument("--command-hold-ms", type=float, default=5.0)
    p.add_argument("--max-answer-lag", type=int, default=200)
    p.add_argument("--range-v", type=float, default=10.0)
    p.add_argument("--noise-n", type=float, default=0.05)
    a = p.parse_args()

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([a.listen]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    reading_key = f"bws/{a.unit}/io/reading"
    command_key = f"bws/{a.unit}/io/command"
    publisher = session.declare_publisher(reading_key, express=True)

    lock = threading.Lock()
    inbox = []  # (frame, arrival time)
    malformed = [0]

    def on_command(sample):
        b = bytes(sample.payload.to_bytes())
        if len(b) != COMMAND.size or b[0] != VERSION:
            malformed[0] += 1
            return
        with lock:
            inbox.append((COMMAND.unpack(b), time.monotonic()))

    _sub = session.declare_subscriber(command_key, on_command)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    gate = Gate(a.watchdog_ms / 1000.0, a.command_hold_ms / 1000.0, a.range_v, a.max_answer_lag)
    sea = Sea()
    seq, sent, latency_us = 0, {}, NO_LATENCY
    t0 = prev = time.monotonic()
    next_t = t0 + 0.001
    announced = False
    count = 0
    while not stop.is_set():
        time.sleep(max(0.0, next_t - time.monotonic()))
        next_t += 0.001
        now = time.monotonic()
        if now - next_t > 0.05:
            next_t = now + 0.001  # far behind: resynchronize, never burst
        with lock:
            arrived, inbox[:] = list(inbox), []
        for (_v, _flags, _r, session_id, cseq, answers, volts), at in arrived:
            if gate.offer(session_id, cseq, answers, volts, at, seq):
                if answers in sent:
                    latency_us = min(NO_LATENCY - 1, int((at - sent[answers]) * 1e6))
        sea.step(gate.output, now - prev)
        prev = now
        seq = (seq + 1) & 0xFFFFFFFF
        volts = gate.tick(now, seq)
        force = sea.force() + random.gauss(0.0, a.noise_n)
        session_id, cseq = gate.last or (0, 0)
        encoder = int(round(sea.angle * COUNTS_PER_REV / (2 * math.pi)))
        encoder = (encoder + 2**31) % 2**32 - 2**31  # an i32 register wraps
        frame = READING.pack(
            VERSION, ENCODER, gate.faults(), seq, int((now - t0) * 1e6),
            int(round(force * 1000)), force, encoder, 0.0, 0.0, volts,
            session_id, cseq, latency_us,
        )
        publisher.put(frame)
        sent[seq] = now
        sent.pop((seq - 256) & 0xFFFFFFFF, None)
        count += 1
        if not announced:
            print(json.dumps({"event": "ready", "service": "python-io-node", "unit": a.unit,
                              "reading_key": reading_key, "command_key": command_key}),
                  flush=True)
            announced = True
    print(json.dumps({"event": "stopped", "service": "python-io-node", "readings": count,
                      "watchdog_trips": gate.trips, "commands_refused": gate.refused,
                      "malformed": malformed[0]}), flush=True)
    session.close()


if __name__ == "__main__":
    main()
