"""Set a support target and read the status of a bws unit over Zenoh, from Python.

Needs only `pip install eclipse-zenoh==1.10.2`. BWS_CONNECT is the supervisor's endpoint
(tcp/127.0.0.1:7448 by default; a router's endpoint in client mode), BWS_UNIT the unit.
"""
import json
import os
import time

import zenoh

UNIT = os.environ.get("BWS_UNIT", "bws1")
ENDPOINT = os.environ.get("BWS_CONNECT", "tcp/127.0.0.1:7448")
COMMAND_KEY = f"bws/{UNIT}/supervisor/command"


def command(session, body, timeout_s=2.0):
    """Sends one command; returns the supervisor's reply, or None if nobody answered."""
    body = {"version": 1, "client": "python-example", **body}
    for reply in session.get(COMMAND_KEY, payload=json.dumps(body), timeout=timeout_s):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
        raise RuntimeError(reply.err.payload.to_string())
    return None


config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([ENDPOINT]))
config.insert_json5("scouting/multicast/enabled", "false")

with zenoh.open(config) as session:
    # The session connects in the background: ask for the status until the supervisor answers.
    deadline = time.monotonic() + 10.0
    while (reply := command(session, {"command": "status"})) is None:
        if time.monotonic() > deadline:
            raise SystemExit(f"no supervisor answered on {COMMAND_KEY} at {ENDPOINT}")

    # The patient first: the supervisor starts nothing, and takes no support in %, without a
    # mass (the loop arrests a fall with the patient's weight).
    reply = command(session, {"command": "set_patient", "mass_kg": 75})
    print("patient 75 kg:", "accepted" if reply["accepted"] else "rejected", "-", reply["message"])

    reply = command(session, {"command": "set_support", "percent_bw": 30})
    print("set 30 %:", "accepted" if reply["accepted"] else "rejected", "-", reply["message"])

    reply = command(session, {"command": "set_support", "force_n": 900})
    print("set 900 N:", "accepted" if reply["accepted"] else "rejected", "-", reply["message"])

    status = command(session, {"command": "status"})["status"]
    print(f"state {status['state']}, target {status['target_n']:.1f} N, force {status['force_n']:.1f} N")

    # The status is also published at 10 Hz and on every change.
    subscriber = session.declare_subscriber(f"bws/{UNIT}/supervisor/status")
    live = json.loads(subscriber.recv().payload.to_string())
    print(f"live status: state {live['state']}, setpoint {live['setpoint_n']:.1f} N")
