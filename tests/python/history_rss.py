"""A measurement, run by hand (no test runs it): does answering history queries grow a control
loop's memory? Starts one `bws-control-loop` (simulated SEA, no supervisor, `--no-rt`) on
127.0.0.1:PORT, asks for `bws/<unit>/loop/history` every PERIOD seconds for MINUTES, and
prints the loop's RSS every 10 s. Two binaries side by side compare two builds:

    python tests/python/history_rss.py target/release/bws-control-loop 7811 3 1.0

Needs the Zenoh Python client of the Rust release (`eclipse-zenoh==1.10.2`, in the venv
tests/run.sh makes). docs/measurements.md has the figures (19.5 -> 33.2 MB before the
batch-by-batch reply, 19.4 -> 23.7 MB after).
"""
import subprocess, sys, time, zenoh, json
binary, port, minutes, period = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
unit = f"rss{port}"
p = subprocess.Popen([binary, "run", "--unit", unit, "--listen", f"tcp/127.0.0.1:{port}", "--no-rt"],
                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
for line in p.stdout:
    if '"ready"' in line:
        break
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
def rss():
    for l in open(f"/proc/{p.pid}/status"):
        if l.startswith("VmRSS"):
            return int(l.split()[1]) / 1024
t0 = time.time(); last = -10; queries = 0
while time.time() - t0 < minutes * 60:
    n = 0
    for r in s.get(f"bws/{unit}/loop/history", timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            n += 1
    queries += 1
    if time.time() - last >= 10:
        last = time.time()
        print(f"{time.time()-t0:6.0f} s  queries {queries:4d}  replies {n:3d}  rss {rss():6.1f} MB", flush=True)
    time.sleep(period)
p.terminate(); p.wait()
