#!/usr/bin/env python3
"""Writes the small seed corpora of the fuzz harnesses (fuzz/corpus/<target>/) from the
bundled configs/ and datasets/. Points are cut down (S6 only, a 10 deg pressure grid) so
that each seed stays a few kB. Run from the repository root; the output is committed."""
import glob, json, os, struct

root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
out = os.path.join(root, "fuzz", "corpus")

def put(target, name, data):
    d = os.path.join(out, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)

def rd(p):
    with open(os.path.join(root, p), "rb") as f:
        return f.read()

# JSON configs: first byte picks the loader (fuzz_json_configs.cc).
for p in ["configs/d12_simple.json", "configs/d12_testbed.json", "configs/d12_damper_trial.json",
          "configs/d12_truck_moa_staged.json", "configs/mwm6_mendes.json"]:
    put("json_configs", "engine_" + os.path.basename(p), b"\x00" + rd(p))
for p in glob.glob(os.path.join(root, "configs/operating_points/*.json")):
    put("json_configs", "op_" + os.path.basename(p), b"\x01" + rd(os.path.relpath(p, root)))
for p in ["tests/golden/solver.json", "tests/data/solver_max_steps_5.json"]:
    put("json_configs", "solver_" + os.path.basename(p), b"\x02" + rd(p))
for p in ["configs/fits/d12_simple_truth.json", "configs/fits/peer_reduced.json"]:
    put("json_configs", "fit_" + os.path.basename(p), b"\x03" + rd(p))
for p in ["configs/checks/d12_simple_truth.json"]:
    put("json_configs", "check_" + os.path.basename(p), b"\x04" + rd(p))

# DAT: header with small counts, and the first channel's bytes (fuzz_dat.cc).
for p in sorted(glob.glob(os.path.join(root, "datasets/d12_simple_truth/raw/1500rpm_*.DAT"))):
    text = open(p, encoding="latin-1").read()
    lines, first_file = [], None
    for line in text.splitlines():
        if line.startswith("220,") and line[4:].strip().isdigit():
            line = "220,%d" % min(int(line[4:]), 16)
        if line.startswith("211,") and first_file is None:
            first_file = line[4:].strip()
        lines.append(line)
    header = ("\n".join(lines) + "\n").encode("latin-1")
    blob = rd(os.path.relpath(os.path.join(os.path.dirname(p), first_file), root))[:64] if first_file else b""
    put("dat", os.path.basename(p), struct.pack("<H", len(header)) + header + blob)

# Raw records: the simple-truth campaign's metadata (their DAT files are beside them).
for p in sorted(glob.glob(os.path.join(root, "datasets/d12_simple_truth/raw/*.json"))):
    put("raw_record", os.path.basename(p), rd(os.path.relpath(p, root)))

# Points (cut down) and a campaign index (fuzz_point_campaign.cc).
def small_point(p):
    d = json.loads(rd(p))
    d["speed"] = [s for s in d["speed"] if s["instrument"] == "s6"]
    for q in d["pressure"]:
        k = int(round(10.0 / q["step_deg"]))
        q["pressure_bar"] = q["pressure_bar"][::k]
        if "sigma_bar" in q:
            q["sigma_bar"] = q["sigma_bar"][::k]
        q["step_deg"] = 10.0
    return json.dumps(d).encode()
for p in ["datasets/d12_simple_truth/points/1500rpm_100pct.json", "datasets/mendes2008/mwm6_1500rpm_full_load.json"]:
    put("point_campaign", "point_" + os.path.basename(p), b"\x00" + small_point(p))
put("point_campaign", "campaign.json", b"\x01" + rd("datasets/d12_simple_truth/campaign.json"))

# Pressure CSV: option byte (delimiter index | closure << 2 | rad 32 | MPa 64 | peak 128).
put("pressure_csv", "mendes_semicolon_MPa_mean.csv", bytes([1 | (1 << 2) | 64 | 128]) + rd("datasets/mendes2008/pressure_data.csv"))
put("pressure_csv", "golden_semicolon_bar.csv", bytes([1]) + rd("tests/data/golden_pressure.csv"))
