#!/usr/bin/python3
"""Summarises the blind diagnosis suite (issue 11): reads every case's diagnosis.json and the
truth engine's fit.json under OUT (run.sh's layout) and writes OUT/summary.md and
OUT/summary.json:

- the class-level confusion matrix: truth class (the case's first class; "none" for effect-free
  cases) against selected[0].class ("none" when nothing was selected);
- top-1 accuracy on the detectable cases (single effects and pairs; a pair counts as right when
  selected[0] is one of its classes), and how many pairs were found whole;
- the false-alarm rate on the effect-free cases (anything selected);
- how the parameter-error controls were classified (and whether the named parameter is the
  changed one);
- near-limit behaviour: right / honestly not significant (nothing selected) / wrong;
- shrinkage: the diagnosis's final chi2 against the truth model's own chi2 (within 10 %?).

    /usr/bin/python3 benchmarks/diagnosis/summarise.py --out build/bench-diagnosis [--check] [CASE ...]

Standard library only. --check: exit 1 unless every case summarised got its expected top-1
class, or, near the detection limit, nothing (the CI gate). A case whose diagnosis is missing counts as not run (exit 1 with --check)."""
import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
CLASSES = ["driveline", "encoder_mount", "damper_law", "sensor_offset", "aux_torque", "cylinder_deviation",
           "conrod", "friction", "turbo_compound", "clutch_stage", "parameter_error"]


def load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def fmt(x, f="%.1f"):
    return "-" if x is None else f % x


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--check", action="store_true")
    ap.add_argument("cases", nargs="*")
    a = ap.parse_args()
    man = json.load(open(os.path.join(HERE, "cases.json")))
    cases = [c for c in man["cases"] if not a.cases or c["name"] in a.cases]
    rows = []
    for c in cases:
        d = os.path.join(a.out, c["name"])
        diag = load(os.path.join(d, "diagnosis", "diagnosis.json"))
        tfit = load(os.path.join(d, "truth_fit", "fit.json"))
        run = load(os.path.join(d, "run.json")) or {}
        r = {"name": c["name"], "kind": c["kind"], "strength": c["strength"], "truth": c["classes"],
             "ci": bool(c.get("ci")), "ran": diag is not None}
        truth_top = c["classes"][0] if c["classes"] else "none"
        r["truth_top"] = truth_top
        if diag is not None:
            sel = diag.get("selected", [])
            r["selected"] = [s.get("class") for s in sel]
            r["selected_names"] = [s.get("name") for s in sel]
            r["top1"] = r["selected"][0] if sel else "none"
            base = diag.get("baseline", {})
            r["baseline_chi2"] = base.get("chi2")
            r["baseline_chi2_per_dof"] = base.get("chi2_per_dof")
            r["baseline_converged"] = base.get("converged")
            v = diag.get("verdict", {})
            r["final_chi2"] = v.get("final_chi2")
            r["significant_gap"] = v.get("significant_gap")
            r["diagnose_total_s"] = diag.get("timings", {}).get("total_s")
            steps = diag.get("steps") or []
            if steps:
                r["holdout_chi2_before"] = steps[0].get("holdout_chi2_before")
                r["holdout_chi2_after"] = steps[-1].get("holdout_chi2_after")
            if c["kind"] == "pair":
                r["right"] = r["top1"] in c["classes"]
                r["pair_whole"] = all(k in r["selected"] for k in c["classes"])
            else:
                r["right"] = r["top1"] == truth_top
            if c["kind"] == "param_error":
                r["parameter_named"] = any(c.get("parameter", "@") in (n or "") for n in r["selected_names"])
        if tfit is not None and tfit.get("ran", True):
            r["truth_chi2"] = 2.0 * tfit["final_cost"]
            r["truth_converged"] = tfit.get("converged")
        if r.get("final_chi2") is not None and r.get("truth_chi2"):
            r["shrink_ratio"] = r["final_chi2"] / r["truth_chi2"]
            r["within_10pct"] = r["shrink_ratio"] <= 1.10
        if r.get("baseline_chi2") is not None and r.get("truth_chi2"):
            r["baseline_ratio"] = r["baseline_chi2"] / r["truth_chi2"]
        r["run"] = run
        rows.append(r)

    ran = [r for r in rows if r["ran"]]
    # Confusion matrix over single, null and parameter-error cases (pairs listed apart).
    labels = ["none"] + CLASSES
    conf = {}
    for r in ran:
        if r["kind"] == "pair":
            continue
        conf.setdefault(r["truth_top"], {}).setdefault(r["top1"], 0)
        conf[r["truth_top"]][r["top1"]] += 1
    used_truth = [l for l in labels if l in conf]
    used_pred = [l for l in labels if any(l in conf[t] for t in conf)]
    used_pred += sorted({p for t in conf for p in conf[t]} - set(used_pred))

    def rate(sel):
        n = len(sel)
        k = sum(1 for r in sel if r.get("right"))
        return k, n

    det = [r for r in ran if r["strength"] == "detectable" and r["kind"] in ("single", "pair")]
    k_det, n_det = rate(det)
    nulls = [r for r in ran if r["kind"] == "null"]
    fa = sum(1 for r in nulls if r["top1"] != "none")
    params = [r for r in ran if r["kind"] == "param_error"]
    near = [r for r in ran if r["strength"] == "near_limit"]
    near_right = sum(1 for r in near if r["right"])
    near_ns = sum(1 for r in near if r["top1"] == "none")
    near_wrong = len(near) - near_right - near_ns
    shr = [r for r in ran if "shrink_ratio" in r and r["kind"] != "null"]
    shr_ok = sum(1 for r in shr if r["within_10pct"])
    pairs = [r for r in ran if r["kind"] == "pair"]

    S = {"format": "flywheel-diagnosis-suite-summary/1", "cases_run": len(ran), "cases": len(rows),
         "top1_detectable": {"right": k_det, "of": n_det, "rate": k_det / n_det if n_det else None, "target": 0.95},
         "pairs_whole": {"found": sum(1 for r in pairs if r.get("pair_whole")), "of": len(pairs)},
         "false_alarms": {"count": fa, "of": len(nulls), "rate": fa / len(nulls) if nulls else None, "target": 0.05},
         "parameter_error_controls": [{"name": r["name"], "top1": r["top1"], "selected": r.get("selected_names"),
                                       "parameter_named": r.get("parameter_named"),
                                       "called_missing_physics": r["top1"] not in ("parameter_error", "none")}
                                      for r in params],
         "near_limit": {"right": near_right, "not_significant": near_ns, "wrong": near_wrong, "of": len(near)},
         "shrinkage": {"within_10pct": shr_ok, "of": len(shr)},
         "confusion": conf, "rows": rows}

    L = []
    L.append("# Blind diagnosis suite (issue 11)\n")
    L.append("%d of %d cases diagnosed (`make bench-diagnosis`; cases in benchmarks/diagnosis/cases.json).\n"
             % (len(ran), len(rows)))
    L.append("| figure | value | target |")
    L.append("|---|---|---|")
    L.append("| top-1 class, detectable single and pair cases | %d / %d%s | >= 95 %% |"
             % (k_det, n_det, (" (%.0f %%)" % (100.0 * k_det / n_det)) if n_det else ""))
    L.append("| pairs found whole (both classes selected) | %d / %d | |" % (S["pairs_whole"]["found"], len(pairs)))
    L.append("| false alarms, effect-free cases | %d / %d%s | <= 5 %% |"
             % (fa, len(nulls), (" (%.0f %%)" % (100.0 * fa / len(nulls))) if nulls else ""))
    L.append("| parameter-error controls called missing physics | %d / %d | 0 |"
             % (sum(1 for p in S["parameter_error_controls"] if p["called_missing_physics"]), len(params)))
    L.append("| near limit: right / not significant / wrong | %d / %d / %d (of %d) | no wrong |"
             % (near_right, near_ns, near_wrong, len(near)))
    L.append("| final chi2 within 10 %% of the truth model's | %d / %d | all |" % (shr_ok, len(shr)))
    L.append("")
    L.append("## Confusion matrix (truth class vs selected[0].class; single, effect-free and parameter-error cases)\n")
    if conf:
        L.append("| truth \\ top-1 | " + " | ".join(used_pred) + " |")
        L.append("|---|" + "---|" * len(used_pred))
        for t in used_truth:
            L.append("| %s | " % t + " | ".join(str(conf[t].get(p, "")) for p in used_pred) + " |")
    else:
        L.append("(no case diagnosed)")
    L.append("")
    L.append("## Per case\n")
    L.append("| case | kind | strength | truth | selected (in order) | right | baseline chi2/dof | final chi2 | truth chi2 "
             "| final/truth | held-out chi2 before -> after | diagnose s |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if not r["ran"]:
            L.append("| %s | %s | %s | %s | NOT RUN | | | | %s | | | |" % (
                r["name"], r["kind"], r["strength"], ", ".join(r["truth"]) or "none", fmt(r.get("truth_chi2"))))
            continue
        right = "yes" if r.get("right") else ("not significant" if r["top1"] == "none" and r["strength"] == "near_limit" else "NO")
        if r["kind"] == "pair" and r.get("right"):
            right += " (whole)" if r.get("pair_whole") else " (one of two)"
        hold = "-" if r.get("holdout_chi2_before") is None else "%s -> %s" % (
            fmt(r.get("holdout_chi2_before")), fmt(r.get("holdout_chi2_after")))
        L.append("| %s | %s | %s | %s | %s | %s | %s%s | %s | %s | %s | %s | %s |" % (
            r["name"], r["kind"], r["strength"], ", ".join(r["truth"]) or "none",
            ", ".join(r.get("selected_names") or []) or "none", right, fmt(r.get("baseline_chi2_per_dof"), "%.3f"),
            "" if r.get("baseline_converged", True) else " (unconverged)", fmt(r.get("final_chi2")),
            fmt(r.get("truth_chi2")), fmt(r.get("shrink_ratio"), "%.3f"), hold, fmt(r.get("diagnose_total_s"))))
    L.append("")
    if params:
        L.append("## Parameter-error controls\n")
        for p in S["parameter_error_controls"]:
            L.append("- %s: top-1 %s; selected %s; the changed parameter named: %s" % (
                p["name"], p["top1"], ", ".join(p["selected"] or []) or "none",
                "yes" if p["parameter_named"] else "no"))
        L.append("")
    md = "\n".join(L) + "\n"
    os.makedirs(a.out, exist_ok=True)
    for fn, text in (("summary.md", md), ("summary.json", json.dumps(S, indent=1) + "\n")):
        tmp = os.path.join(a.out, "." + fn + ".tmp")
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, os.path.join(a.out, fn))
    sys.stdout.write(md)
    print("written: %s, %s" % (os.path.join(a.out, "summary.md"), os.path.join(a.out, "summary.json")))
    if a.check:
        # Right, or (near the limit only) honestly nothing significant.
        bad = [r["name"] for r in rows
               if not r["ran"] or not (r.get("right") or (r["strength"] == "near_limit" and r["top1"] == "none"))]
        if bad:
            print("bench-diagnosis --check: FAILED: " + ", ".join(bad), file=sys.stderr)
            return 1
        print("bench-diagnosis --check: all %d cases classified as their truth says (or, near the limit, "
              "not significant)" % len(rows))
    if len(ran) < len(rows):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
