#!/usr/bin/python3
"""Measures how strong each case's withheld effect is (issue 11's blind suite), two ways:

1. raw: the truth's true interval-mean speeds (campaign truth/*.json: perfect wheel, perfect
   clock) minus those of an effect-free campaign on the same map and seed-independent pressure
   (the synthesised nominal pressure is deterministic), decomposed into orders 0.5..12 per point
   and instrument, against the order-cell noise floor sigma*sqrt(2/N) (sigma: the mean of the
   samples' sigma_rpm, N samples per cycle);
2. fitted: chi2 of the simple model fitted to the campaign minus chi2 of the truth engine fitted
   to it with the same free set. This is the part of the effect the fitted parameters cannot
   absorb, i.e. about what a likelihood-ratio test on the right candidate sees.

    /usr/bin/python3 benchmarks/diagnosis/measure.py [--build build] [--work DIR] [--no-fit] [CASE ...]

Writes DIR/strengths.json and prints one line per case. Runs `flywheel synth` and `flywheel fit`
(about 25 s per case on 2 cores with the fits)."""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))


def run(cmd, log):
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    return r.returncode


def orders(x):
    """cos/sin parts [rpm] of orders 0.5..12 of one cycle of uniformly spaced samples."""
    n = len(x)
    th = (np.arange(n) + 0.5) * 4 * math.pi / n       # mid-interval angles over 720 deg
    out = {}
    for k in range(1, 25):
        o = 0.5 * k
        a = 2.0 / n * np.sum(x * np.cos(o * th))
        b = 2.0 / n * np.sum(x * np.sin(o * th))
        out[o] = math.hypot(a, b)
    return out


def synth(build, cfg, out, log):
    if os.path.isdir(out):
        shutil.rmtree(out)
    return run([os.path.join(build, "flywheel"), "synth", cfg, "--out", out, "--quiet"], log)


def fit_here(build, src, campaign, out, log, body_rename=False):
    """Runs a case's fit config against `campaign` (a copy written next to the outputs).
    With body_rename, instruments on a body the engine lacks are renamed to the flywheel in a
    copy of the campaign (what `unmodelled_bodies: rigid` does inside flywheel)."""
    cfg = json.load(open(src))
    base = os.path.dirname(os.path.abspath(src))
    cfg["engine"] = os.path.normpath(os.path.join(base, cfg["engine"]))
    cfg.pop("unmodelled_bodies", None)
    cfg["options"]["progress"] = False
    if body_rename:
        cdir = campaign.replace("campaign.json", "")
        rdir = out + "_campaign"
        if os.path.isdir(rdir):
            shutil.rmtree(rdir)
        shutil.copytree(cdir, rdir)
        for fn in os.listdir(os.path.join(rdir, "points")):
            p = os.path.join(rdir, "points", fn)
            d = json.load(open(p))
            for s in d["speed"]:
                if s["body"] != "flywheel":
                    s["body"] = "flywheel"
            json.dump(d, open(p, "w"))
        campaign = os.path.join(rdir, "campaign.json")
    cfg["data"]["campaign"] = os.path.abspath(campaign)
    os.makedirs(out, exist_ok=True)
    path = out + ".json"
    json.dump(cfg, open(path, "w"), indent=1)
    rc = run([os.path.join(build, "flywheel"), "fit", path, "--out", out], log)
    if rc != 0:
        return None
    r = json.load(open(os.path.join(out, "fit.json")))
    hold = sum(b["chi2"] for b in r["blocks"] if b["holdout"])
    return {"chi2": 2 * r["final_cost"], "dof": r["dof"], "converged": r["converged"],
            "iterations": r["iterations"], "wall_s": r["wall_seconds"], "holdout_chi2": hold}


def table(man, res):
    print("| case | strength | truth | largest raw order difference (point/instrument, order: rpm) | x floor |"
          " chi2 simple | chi2 truth | delta chi2 (fitted) | delta chi2 (held out) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in man["cases"]:
        r = res.get(c["name"])
        if not r or not r.get("synth_ok"):
            print("| %s | %s | %s | not measured | | | | | |" % (c["name"], c["strength"], c["truth"]))
            continue
        best = max(r["raw"].items(), key=lambda kv: kv[1]["max_ratio"])
        o, amp = best[1]["top"][0]
        fs, ft = r.get("fit_simple") or {}, r.get("fit_truth") or {}
        print("| %s | %s | %s | %s, %g: %.4f | %.1f | %s | %s | %s | %s |" % (
            c["name"], c["strength"], c["truth"], best[0], o, amp, best[1]["max_ratio"],
            "%.1f" % fs["chi2"] if fs else "-", "%.1f" % ft["chi2"] if ft else "-",
            "%.1f" % r["delta_chi2"] if "delta_chi2" in r else "-",
            "%.1f" % r["delta_holdout_chi2"] if "delta_holdout_chi2" in r else "-"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--work", default="/tmp/flywheel-diagnosis-measure")
    ap.add_argument("--no-fit", action="store_true")
    ap.add_argument("--table", action="store_true", help="print DIR/strengths.json as a markdown table and stop")
    ap.add_argument("cases", nargs="*")
    a = ap.parse_args()
    man = json.load(open(os.path.join(HERE, "cases.json")))
    if a.table:
        return table(man, json.load(open(os.path.join(a.work, "strengths.json"))))
    cases = [c for c in man["cases"] if not a.cases or c["name"] in a.cases]
    os.makedirs(a.work, exist_ok=True)
    res_path = os.path.join(a.work, "strengths.json")
    results = json.load(open(res_path)) if os.path.exists(res_path) else {}
    # Effect-free reference campaigns per map (and instrument set), same instruments.
    nulls = {}
    for c in cases:
        d = os.path.join(HERE, c["dir"])
        out = os.path.join(a.work, c["name"])
        if synth(a.build, os.path.join(d, "synth.json"), out, out + "_synth.log") != 0:
            print("%-24s synth FAILED (%s_synth.log)" % (c["name"], out))
            results[c["name"]] = {"synth_ok": False}
            continue
        key = c["map"]
        if key not in nulls:
            cfg = json.load(open(os.path.join(d, "synth.json")))
            cfg["truth_engine"] = os.path.join(ROOT, "configs", "d12_simple.json")
            cfg["instruments"]["s6"]["body"] = "flywheel"
            cfg["instruments"]["rotec"] = {"clock_hz": 1.0e9, "body": "flywheel", "scaler": "extrapolate",
                                           "pulses_per_rev": 1800, "teeth": 720}
            p = os.path.join(a.work, "null_map_%s.json" % key)
            json.dump(cfg, open(p, "w"), indent=1)
            nout = os.path.join(a.work, "null_map_%s" % key)
            if synth(a.build, p, nout, nout + ".log") != 0:
                sys.exit("null synth failed: " + nout + ".log")
            nulls[key] = nout
        raw = {}
        worst = 0.0
        for pn in c["points"] + c["holdout"]:
            t = json.load(open(os.path.join(out, "truth", pn + ".json")))
            t0 = json.load(open(os.path.join(nulls[key], "truth", pn + ".json")))
            pt = json.load(open(os.path.join(out, "points", pn + ".json")))
            for s in pt["speed"]:
                inst = s["instrument"]
                if inst not in c["instruments"]:
                    continue
                x = np.array(t[inst + "_speed_rpm"]) - np.array(t0[inst + "_speed_rpm"])
                n = len(x)
                floor = float(np.mean(s["sigma_rpm"])) * math.sqrt(2.0 / n)
                od = orders(x)
                top = sorted(od.items(), key=lambda kv: -kv[1])[:3]
                raw["%s/%s" % (pn, inst)] = {"floor_rpm": floor, "top": [[o, amp] for o, amp in top],
                                             "max_ratio": top[0][1] / floor}
                worst = max(worst, top[0][1] / floor)
        r = {"synth_ok": True, "raw": raw, "raw_max_ratio": worst}
        if a.no_fit:
            for k in ("fit_simple", "fit_truth", "delta_chi2", "delta_holdout_chi2"):
                if k in results.get(c["name"], {}):
                    r[k] = results[c["name"]][k]
        else:
            camp = os.path.join(out, "campaign.json")
            rename = any(s["body"] != "flywheel" for s in json.load(open(os.path.join(out, "points", c["points"][0] + ".json")))["speed"])
            fs = fit_here(a.build, os.path.join(d, "fit.json"), camp, out + "_fit_simple", out + "_fit_simple.log", rename)
            ft = fit_here(a.build, os.path.join(d, "fit_truth.json"), camp, out + "_fit_truth", out + "_fit_truth.log")
            r["fit_simple"], r["fit_truth"] = fs, ft
            if fs and ft:
                r["delta_chi2"] = fs["chi2"] - ft["chi2"]
                r["delta_holdout_chi2"] = fs["holdout_chi2"] - ft["holdout_chi2"]
        results[c["name"]] = r
        json.dump(results, open(res_path, "w"), indent=1)
        line = "%-24s raw max %7.1f x floor" % (c["name"], worst)
        best = max(raw.items(), key=lambda kv: kv[1]["max_ratio"])
        line += "  (%s order %g: %.4f rpm, floor %.4f)" % (best[0], best[1]["top"][0][0], best[1]["top"][0][1],
                                                         best[1]["floor_rpm"])
        if "delta_chi2" in r:
            line += "  chi2 simple %.1f truth %.1f  delta %.1f  holdout delta %.1f  (%.1f s, %.1f s)" % (
                r["fit_simple"]["chi2"], r["fit_truth"]["chi2"], r["delta_chi2"], r["delta_holdout_chi2"],
                r["fit_simple"]["wall_s"], r["fit_truth"]["wall_s"])
        elif not a.no_fit:
            line += "  fit FAILED (%s_fit_*.log)" % out
        print(line, flush=True)


if __name__ == "__main__":
    main()
