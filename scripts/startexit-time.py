#!/usr/bin/env python3
"""Times the start and exit of a lockstep fleet, spawned as launch.sh does (agents, then plant).

usage: startexit-time.py BIN_DIR N [TAG]; prints one line of JSON.
The scenario is formation-bench's ring(N, 0.01, 1.0) (bench/src/scen.rs): 101 steps.
start = spawn of the first process -> the plant's "time starts" line
exit  = the plant's "ran ... steps" line -> the last process's stderr closed
cpu_s = the children's user + system time over the whole run; leftovers = files of the prefix
"""
import glob, json, math, os, resource, selectors, subprocess, sys, tempfile, time


def ring(n, h, duration):
    s = (f'description = "bench ring of {n}"\nh = {h}\nduration = {duration}\n\n'
         '[limits]\nv_max = 0.15\nw_max = 1.5\n\n[gains]\nc_chi = 5.0\nc_theta = 1.0\n'
         'c_gamma = 2.0\nk = 1.0\nl = 0.5\nk_theta = 0.3\nk_chi = "vmax_minus_vr"\n')
    for i in range(n):
        phase = 2 * math.pi * i / n
        s += (f'\n[[agents]]\nid = {i + 1}\nreference = {{ type = "circle", center = [0.0, 0.0], '
              f'radius = 1.0, period = 90.0, phase = {phase!r} }}\n')
    return s


bindir, n = sys.argv[1], int(sys.argv[2])
tag = sys.argv[3] if len(sys.argv) > 3 else "x"
scen = os.path.join(tempfile.mkdtemp(prefix="startexit-"), f"ring{n}.toml")
with open(scen, "w") as f:
    f.write(ring(n, 0.01, 1.0))
prefix = f"fmse{os.getpid()}_"
run = f"se{n}"
env = dict(os.environ, FORMATION_PREFIX=prefix, IOX2_LOG_LEVEL="Error")
sel = selectors.DefaultSelector()
procs = []
t0 = time.monotonic()
def spawn(label, cmd):
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    os.set_blocking(p.stderr.fileno(), False)
    sel.register(p.stderr, selectors.EVENT_READ, (label, p))
    procs.append((label, p))
for i in range(1, n + 1):
    spawn(f"agent{i}", [f"{bindir}/formation-agent", "--scenario", scen, "--id", str(i), "--run", run])
spawn("plant", [f"{bindir}/formation-plant", "--scenario", scen, "--run", run, "--lockstep"])
t_spawned = time.monotonic()
ev = {}
bufs = {}
open_fds = len(procs)
exits = {}
log = []
while open_fds:
    for key, _ in sel.select(timeout=30):
        label, p = key.data
        data = os.read(key.fileobj.fileno(), 65536)
        now = time.monotonic()
        if not data:
            sel.unregister(key.fileobj)
            open_fds -= 1
            exits[label] = now  # stderr closed = process gone (or closing)
            continue
        bufs[label] = bufs.get(label, b"") + data
        while b"\n" in bufs[label]:
            line, bufs[label] = bufs[label].split(b"\n", 1)
            line = line.decode(errors="replace")
            log.append((now - t0, label, line))
            if label == "plant" and "time starts" in line:
                ev["step0"] = now
            if label == "plant" and " steps in " in line and ("ran " in line):
                ev["last"] = now
            if label.startswith("agent") and "joined fleet" in line:
                ev.setdefault("joined_first", now); ev["joined_last"] = now
rcs = {l: p.wait() for l, p in procs}
t_end = time.monotonic()
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
left = glob.glob(f"/dev/shm/{prefix}*") + glob.glob(f"/tmp/iceoryx2/**/{prefix}*", recursive=True)
bad = {l: r for l, r in rcs.items() if r != 0}
out = dict(tag=tag, n=n, spawn_ms=round((t_spawned - t0) * 1e3, 1),
           start_ms=round((ev.get("step0", float("nan")) - t0) * 1e3, 1),
           joined_last_ms=round((ev.get("joined_last", float("nan")) - t0) * 1e3, 1),
           run_ms=round((ev.get("last", float("nan")) - ev.get("step0", float("nan"))) * 1e3, 1),
           exit_ms=round((max(exits.values()) - ev.get("last", float("nan"))) * 1e3, 1),
           reaped_ms=round((t_end - ev.get("last", float("nan"))) * 1e3, 1),
           cpu_s=round(ru.ru_utime + ru.ru_stime, 3), bad=bad, leftovers=len(left))
print(json.dumps(out))
if os.environ.get("SE_LOG"):
    with open(os.environ["SE_LOG"], "w") as f:
        for t, l, line in log: f.write(f"{t*1e3:9.1f} [{l}] {line}\n")
