#!/usr/bin/env python3
"""Fits from random starts (issue 16): every free parameter of
benchmarks/random_starts_fit.json starts at a value drawn log-uniformly over its registry
bounds (uniformly for a linear, null-able parameter), seeded per fit. Each fit runs as
`flywheel fit --json` under a wall-clock limit; the outcome is one of
  truth      converged, every estimate within 3 % of the truth (pressure.shift: 0.15 deg)
  elsewhere  converged (Ceres' convergence) to another point
  no-conv    ran to its iteration limit or stopped without convergence
  failed     exit 3: the fit could not run (its start failed), with the reason printed
  crash      any other exit status or a signal
  hang       over the CPU-time limit (--cpu, default 300 s; SIGXCPU), or over a wall-clock
             limit of 10x that
Results: OUT/results.jsonl (one line per fit) and OUT/summary.json; a summary on stdout.
usage: random_starts.py FLYWHEEL N OUT [--seed S] [--jobs J] [--timeout T]"""
import argparse, json, math, os, random, resource, signal, subprocess, sys, time
from concurrent.futures import ThreadPoolExecutor

root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRUTH = {"mass.flywheel.inertia": 2.8, "element.shaft_6_fw.stiffness": 3.498e6, "element.damper.stiffness": 13000.0,
         "element.damper.damping": 50.0, "mass.damper_ring.inertia": 0.2, "pressure.shift": 0.0}

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("flywheel"); ap.add_argument("n", type=int); ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=16); ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--cpu", type=int, default=300)
    a = ap.parse_args()
    os.makedirs(os.path.join(a.out, "starts"), exist_ok=True)
    base = json.load(open(os.path.join(root, "benchmarks/random_starts_fit.json")))
    reg = {r["name"]: r for r in json.loads(subprocess.run(
        [a.flywheel, "print-config", os.path.join(root, "configs/d12_simple.json"), "--json"],
        check=True, capture_output=True, text=True).stdout)}
    base["engine"] = os.path.join(root, "configs/d12_simple.json")
    base["data"]["campaign"] = os.path.join(root, "datasets/d12_simple_truth/campaign.json")
    done = set()
    res_path = os.path.join(a.out, "results.jsonl")
    if os.path.exists(res_path):  # resume
        for line in open(res_path):
            done.add(json.loads(line)["i"])

    def one(i):
        rng = random.Random(a.seed * 1000003 + i)
        cfg = json.loads(json.dumps(base))
        start = {}
        for p in cfg["parameters"]:
            r = reg[p["name"]]
            lo, hi = r["lower"], r["upper"]
            v = math.exp(rng.uniform(math.log(lo), math.log(hi))) if r["parametrisation"] == "log" else rng.uniform(lo, hi)
            p["initial"] = v
            start[p["name"]] = v
        f = os.path.join(a.out, "starts", "%04d.json" % i)
        json.dump(cfg, open(f, "w"), indent=1)
        t0 = time.time()
        def limit():
            resource.setrlimit(resource.RLIMIT_CPU, (a.cpu, a.cpu + 5))
        try:
            pr = subprocess.run([a.flywheel, "fit", f, "--json", "--quiet", "--threads", "1"], capture_output=True,
                                text=True, timeout=10 * a.cpu, preexec_fn=limit)
        except subprocess.TimeoutExpired:
            return {"i": i, "outcome": "hang", "seconds": time.time() - t0, "start": start, "reason": "wall clock"}
        dt = time.time() - t0
        rec = {"i": i, "exit": pr.returncode, "seconds": dt, "start": start}
        if pr.returncode in (-signal.SIGXCPU, -signal.SIGKILL):
            rec["outcome"] = "hang"
            rec["reason"] = "over %d s of CPU time" % a.cpu
        elif pr.returncode == 0:
            j = json.loads(pr.stdout)
            est = {e["name"]: e["value"] for e in j["estimates"]}
            rec["termination"] = j.get("termination")
            rec["iterations"] = j.get("iterations")
            rec["estimates"] = est
            ok = all(abs(est[n] - t) <= (0.15 * math.pi / 180 if t == 0 else 0.03 * abs(t)) for n, t in TRUTH.items())
            rec["outcome"] = "truth" if (j.get("converged") and ok) else "elsewhere" if j.get("converged") else "no-conv"
        elif pr.returncode == 3:
            rec["outcome"] = "failed"
            rec["reason"] = (pr.stderr.strip().splitlines() or ["(none)"])[-1]
        else:
            rec["outcome"] = "crash"
            rec["reason"] = pr.stderr[-500:]
        return rec

    todo = [i for i in range(a.n) if i not in done]
    with open(res_path, "a") as out, ThreadPoolExecutor(a.jobs) as ex:
        for rec in ex.map(one, todo):
            out.write(json.dumps(rec) + "\n")
            out.flush()
            print("fit %4d: %-9s %6.1f s %s" % (rec["i"], rec["outcome"], rec["seconds"], rec.get("reason", "")[:100]),
                  flush=True)
    recs = [json.loads(l) for l in open(res_path)]
    counts = {}
    for r in recs:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    secs = sorted(r["seconds"] for r in recs)
    summary = {"fits": len(recs), "counts": counts, "fraction_truth": counts.get("truth", 0) / max(1, len(recs)),
               "median_seconds": secs[len(secs) // 2] if secs else None, "max_seconds": secs[-1] if secs else None,
               "seed": a.seed, "cpu_limit_s": a.cpu}
    json.dump(summary, open(os.path.join(a.out, "summary.json"), "w"), indent=1)
    print(json.dumps(summary))
    bad = counts.get("crash", 0) + counts.get("hang", 0)
    sys.exit(1 if bad else 0)

main()
