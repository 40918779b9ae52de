#!/usr/bin/python3
"""Writes the blind withheld-effect suite of issue 11: per case a truth engine config (an
extension of configs/d12_simple.json by "base"), a `flywheel synth` config, the diagnosed fit
(the simple model, the same free set in every case), the truth fit (the truth engine, same free
set) and a `flywheel diagnose` config; and the manifest cases.json.

    /usr/bin/python3 benchmarks/diagnosis/gen_cases.py      (from the repository root)

Everything it writes is committed; edit the tables below and re-run it, never the outputs.
The strengths were chosen by measurement (benchmarks/diagnosis/README.md, measure.py)."""
import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = os.path.join(HERE, "cases")
ROOT_FROM_CASE = "../../../.."          # cases/<case>/ -> repository root
SIMPLE = ROOT_FROM_CASE + "/configs/d12_simple.json"

# Operating maps: three fitted points and one held-out point each (a fit of 3 points x 2
# instruments takes about 10 s on 2 cores). Maps D and E hold two loads at one speed, which
# separates pressure-proportional effects (cylinder spread) from load-independent ones.
MAPS = {
    "A": {"fit": [(1000, 1.0), (1500, 0.5), (1900, 1.0)], "holdout": [(1500, 1.0)]},
    "B": {"fit": [(1000, 0.5), (1500, 1.0), (1900, 0.5)], "holdout": [(1250, 0.75)]},
    "C": {"fit": [(1250, 1.0), (1500, 0.5), (1700, 1.0)], "holdout": [(1900, 0.5)]},
    "D": {"fit": [(1000, 1.0), (1500, 1.0), (1500, 0.5)], "holdout": [(1900, 1.0)]},
    "E": {"fit": [(1000, 0.75), (1500, 1.0), (1500, 0.25)], "holdout": [(1700, 0.5)]},
    "F": {"fit": [(1500, 1.0), (1700, 0.5), (1900, 1.0)], "holdout": [(1900, 0.5)]},
}


def point_name(rpm, frac):
    return "%drpm_%dpct" % (rpm, round(100 * frac))


# ---- effects: fragments of a truth engine config ------------------------------------------
def driveline(j_dyno, f_hz, zeta=0.032):
    """Test-bed coupling + dynamometer at the flywheel (configs/d12_testbed.json's values at
    j_dyno = 3.0, 12.5 Hz). k from the two-inertia mode: k = w^2 J1 J2 / (J1 + J2), with
    J1 = 3.7 kg m^2 on the engine side (flywheel, throws, damper, crank-slider mean)."""
    import math
    j1 = 3.7
    jr = j1 * j_dyno / (j1 + j_dyno)
    w = 2 * math.pi * f_hz
    k = w * w * jr
    c = 2 * zeta * math.sqrt(k * jr)
    return {
        "masses": [{"name": "dynamometer", "inertia": j_dyno}],
        "elements": [{"name": "coupling", "from": "flywheel", "to": "dynamometer",
                      "stiffness": round(k, 1), "damping": round(c, 3), "null": "rigid"}],
        "load_mass": "dynamometer",
    }


def encoder_mount(k, c=2.0, j=0.02):
    return {
        "masses": [{"name": "rotec_disc", "inertia": j}],
        "elements": [{"name": "disc_mount", "from": "flywheel", "to": "rotec_disc",
                      "stiffness": k, "damping": c, "null": "rigid"}],
    }


def damper_law(k2, c2):
    return {"elements": [{"name": "damper", "law": {"type": "nonlinear_damper", "k2": k2, "c2": c2}}]}


def sensor_offset(deg):
    return {"extensions": [{"type": "sensor_offset", "offset_deg": deg}]}


def aux(mass, order, cos, sin, name="accessory"):
    return {"extensions": [{"type": "aux_torque", "name": name, "mass": mass, "order": order,
                            "cos_amplitude": cos, "sin_amplitude": sin}]}


def cylinders(gains=None, shifts_deg=None):
    ex = []
    for c in range(1, 7):
        g = (gains or {}).get(c, 0.0)
        s = (shifts_deg or {}).get(c, 0.0)
        if g or s:
            ex.append({"type": "cylinder_deviation", "cylinder": c, "gain": g, "shift_deg": s})
    return {"extensions": ex}


def conrod(delta_j):
    """Dynamically equivalent rod with the simple model's split: m_B = 2.7 = (1 - a) m, a = 0.3,
    so m = 3.857 kg; J_rod = m a (1 - a) l^2 + delta_j (l = 0.255 m)."""
    a, mb, l = 0.3, 2.7, 0.255
    m = mb / (1 - a)
    return {"extensions": [{"type": "conrod_dynamic", "rod_mass": round(m, 6), "cog_fraction": a,
                            "rod_inertia": round(m * a * (1 - a) * l * l + delta_j, 6)}]}


def friction(coulomb=0.0, quadratic=0.0, piston_force=0.0, piston_pressure=0.0):
    return {"extensions": [{"type": "friction", "coulomb": coulomb, "quadratic": quadratic,
                            "piston_force": piston_force, "piston_pressure_coefficient": piston_pressure}]}


def turbo(torque):
    return {"extensions": [{"type": "turbo_compound", "mass": "flywheel", "torque": torque}]}


def shaft_stiffness(name, factor, nominal):
    return {"elements": [{"name": name, "stiffness": round(nominal * factor, 1)}]}


def throw_inertia(name, factor, nominal):
    return {"masses": [{"name": name, "inertia": round(nominal * factor, 6)}]}


def merge(*frags):
    out = {}
    for f in frags:
        for k, v in f.items():
            if isinstance(v, list):
                out.setdefault(k, []).extend(v)
            else:
                out[k] = v
    return out


# ---- the cases --------------------------------------------------------------------------
# name, classes (ordered: the stronger first, by the measured fitted-chi2 gain), strength,
# kind, map, instruments, rotec body, truth fragment, note.
S6R = ["s6", "rotec"]
C = []


def case(name, classes, strength, kind, mp, truth, note, instruments=S6R, rotec_body="flywheel"):
    C.append(dict(name=name, classes=classes, strength=strength, kind=kind, map=mp, truth=truth, note=note,
                  instruments=instruments, rotec_body=rotec_body))


# Singles at two strengths.
case("driveline_det", ["driveline"], "detectable", "single", "D", driveline(3.0, 12.5),
     "test-bed coupling + 3 kg m^2 dynamometer at 12.5 Hz (configs/d12_testbed.json's values)")
case("driveline_near", ["driveline"], "near_limit", "single", "A", driveline(0.11, 12.5),
     "a light downstream rotor, 0.11 kg m^2, on a coupling at 12.5 Hz")
case("driveline_truck_det", ["driveline"], "detectable", "single", "B", driveline(6.0, 8.3, 0.045),
     "a truck-like driveline: 6 kg m^2 at 8.3 Hz, zeta 0.045 (the MOA mode)", instruments=["s6"])
case("mount_det", ["encoder_mount"], "detectable", "single", "A", encoder_mount(1.5e5),
     "Rotec disc 0.02 kg m^2 on 1.5e5 N m/rad (437 Hz, configs/d12_testbed.json's mount)", rotec_body="rotec_disc")
case("mount_near", ["encoder_mount"], "near_limit", "single", "B", encoder_mount(3.2e6, 5.0),
     "Rotec disc on a stiffer mount, 3.2e6 N m/rad (2.0 kHz)", rotec_body="rotec_disc")
case("damper_law_det", ["damper_law"], "detectable", "single", "A", damper_law(3000.0, 60.0),
     "eq. 4.1 on the damper element on top of its linear k1, c1: k2 = 3000, c2 = 60", instruments=["s6"])
case("damper_law_near", ["damper_law"], "near_limit", "single", "C", damper_law(30.0, 0.6),
     "k2 = 30, c2 = 0.6")
case("offset_det", ["sensor_offset"], "detectable", "single", "B", sensor_offset(1.0),
     "encoder zero 1.0 deg after TDC 1")
case("offset_near", ["sensor_offset"], "near_limit", "single", "A", sensor_offset(0.1),
     "encoder zero 0.1 deg after TDC 1")
case("aux_det", ["aux_torque"], "detectable", "single", "E", aux("damper_hub", 1.0, 40.0, -25.0),
     "accessory torque at order 1 on the damper hub (gear train), 47 N m amplitude", instruments=["s6"])
case("aux_near", ["aux_torque"], "near_limit", "single", "B", aux("flywheel", 2.0, 1.5, 0.9),
     "order 2 on the flywheel, 1.75 N m amplitude")
case("aux_fw15_det", ["aux_torque"], "detectable", "single", "C", aux("flywheel", 1.5, -40.0, 40.0),
     "order 1.5 on the flywheel, 57 N m amplitude", instruments=["s6"])
case("cyl_det", ["cylinder_deviation"], "detectable", "single", "D", cylinders(gains={3: 0.04}),
     "cylinder 3's pressure 4 % above the measured cylinder 5's", instruments=["s6"])
case("cyl_near", ["cylinder_deviation"], "near_limit", "single", "E", cylinders(gains={2: -0.0006}),
     "cylinder 2's pressure 0.06 % below")
case("cyl_shift_det", ["cylinder_deviation"], "detectable", "single", "B", cylinders(shifts_deg={1: 1.5}),
     "cylinder 1 burns 1.5 deg late", instruments=["s6"])
case("conrod_det", ["conrod"], "detectable", "single", "F", conrod(-0.035),
     "dynamically equivalent rod, Delta J = -0.035 kg m^2")
case("conrod_near", ["conrod"], "near_limit", "single", "F", conrod(-0.016),
     "Delta J = -0.016 kg m^2")
case("friction_det", ["friction"], "detectable", "single", "B", friction(piston_force=100.0, piston_pressure=0.015),
     "piston-ring friction: 100 N + 1.5 % of the gas force per piston")
case("friction_near", ["friction"], "near_limit", "single", "A", friction(piston_pressure=0.0023),
     "piston-ring friction: 0.23 % of the gas force")
case("turbo_det", ["turbo_compound"], "detectable", "single", "C", turbo(800.0),
     "turbo-compound returning 800 N m to the flywheel (more than a real one: the energy balance hides a constant torque)")
case("turbo_near", ["turbo_compound"], "near_limit", "single", "C", turbo(400.0),
     "turbo-compound returning 400 N m")

# Pairs (classes ordered by the stronger alone first).
case("pair_mount_offset", ["encoder_mount", "sensor_offset"], "detectable", "pair", "A",
     merge(encoder_mount(1.5e5), sensor_offset(0.8)), "compliant Rotec disc (437 Hz) and a 0.8 deg encoder zero",
     rotec_body="rotec_disc")
case("pair_driveline_spread", ["cylinder_deviation", "driveline"], "detectable", "pair", "D",
     merge(driveline(3.0, 12.5), cylinders(gains={1: 0.02, 2: -0.02, 3: 0.01, 4: -0.01, 6: 0.015})),
     "test-bed driveline at 12.5 Hz with a 2 % pressure-gain spread (half orders excited at 1500 rpm)")
case("pair_aux_cyl", ["cylinder_deviation", "aux_torque"], "detectable", "pair", "E",
     merge(aux("damper_hub", 0.5, 25.0, 10.0), cylinders(gains={4: 0.03})),
     "order-0.5 accessory torque on the hub and cylinder 4 +3 %: a shared subspace at one load, split across loads")
case("pair_damper_conrod", ["damper_law", "conrod"], "detectable", "pair", "C",
     merge(damper_law(3000.0, 60.0), conrod(-0.03)), "damper law (k2 3000, c2 60) and the dynamic rod (Delta J -0.03)")

# Effect-free campaigns at three seeds (truth = the simple model).
case("null_seed1", [], "none", "null", "A", {}, "truth = d12_simple, seed 101")
case("null_seed2", [], "none", "null", "B", {}, "truth = d12_simple, seed 202", instruments=["s6"])
case("null_seed3", [], "none", "null", "C", {}, "truth = d12_simple, seed 303")
case("null_disc_rigid", [], "none", "null", "D", encoder_mount(1.97e7, 5.0),
     "the Rotec on its own disc body, mounted at 5 kHz (0.02 kg m^2 on 1.97e7 N m/rad): the diagnosed fit takes it "
     "as rigid (unmodelled_bodies), as the simple model is; the mount's effect is measured below the noise",
     rotec_body="rotec_disc")

# Parameter-error controls on parameters the fit keeps fixed.
case("param_shaft34", ["parameter_error"], "detectable", "param_error", "A",
     shaft_stiffness("shaft_3_4", 1.3, 2.970e6), "element.shaft_3_4.stiffness x 1.3 (fixed in the fit)")
case("param_throw3", ["parameter_error"], "detectable", "param_error", "B",
     throw_inertia("throw3", 0.8, 0.0971), "mass.throw3.inertia x 0.8 (fixed in the fit)")

SEEDS = {c["name"]: 1000 + 17 * i for i, c in enumerate(C)}
SEEDS.update({"null_seed1": 101, "null_seed2": 202, "null_seed3": 303})
# Which parameter each case's truth changes, for the parameter-error controls.
PARAM_TRUTH = {"param_shaft34": "element.shaft_3_4.stiffness", "param_throw3": "mass.throw3.inertia"}
CI = {"driveline_truck_det", "pair_driveline_spread", "null_seed2", "param_shaft34"}

FREE = [
    {"name": "mass.flywheel.inertia"},
    {"name": "element.shaft_6_fw.stiffness"},
    {"name": "element.damper.stiffness"},
    {"name": "element.damper.damping"},
    {"name": "mass.damper_ring.inertia"},
    {"name": "pressure.shift"},
]


def write(path, obj):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")


def main():
    manifest = {"format": "flywheel-diagnosis-suite/1",
                "description": "Blind withheld-effect campaigns for flywheel diagnose (issue 11). Made by "
                               "benchmarks/diagnosis/gen_cases.py; run by benchmarks/diagnosis/run.sh (make bench-diagnosis).",
                "diagnosed_model": "configs/d12_simple.json",
                "cases": []}
    for c in C:
        name = c["name"]
        d = os.path.join(CASES, name)
        mp = MAPS[c["map"]]
        fit_pts = [point_name(*p) for p in mp["fit"]]
        hold_pts = [point_name(*p) for p in mp["holdout"]]
        truth = {"base": SIMPLE, "name": "truth_" + name,
                 "description": "Truth of benchmark case " + name + ": d12_simple with " + c["note"] + "."}
        truth.update(c["truth"])
        write(os.path.join(d, "truth.json"), truth)
        instruments = {"s6": {"clock_hz": 5.0e6, "body": "flywheel", "spacing_error_rms_deg": 0.0}}
        # The Rotec is always recorded (the pressure's tooth time base); S6-only cases fit S6 alone.
        if True:
            instruments["rotec"] = {"clock_hz": 1.0e9, "body": c["rotec_body"], "scaler": "extrapolate",
                                    "pulses_per_rev": 1800, "teeth": 720, "trigger_angle_deg": 0,
                                    "spacing_error_rms_deg": 0.0}
        instruments["pressure"] = {"cylinder": 5, "gain_V_per_bar": 0.05, "offset_V": 0.5, "drift_V_per_s": 0.02,
                                   "noise_V": 0.002, "rate_hz": 50000, "bits": 16}
        synth = {"name": name, "description": "Benchmark case " + name + " (" + c["note"] + ").",
                 "note": "No cycle-to-cycle variation, so that the measured cylinder's cycle-mean pressure replicated "
                         "to all cylinders is the truth's forcing except where the case withholds a cylinder effect.",
                 "truth_engine": "truth.json", "seed": SEEDS[name], "cycles": 8, "warmup_cycles": 2,
                 "motion_step_deg": 0.1, "write_raw": False,
                 "variation": {"soc_rms_deg": 0.0, "fuel_rms_relative": 0.0},
                 "instruments": instruments,
                 "points": [{"name": point_name(r, f), "speed_rpm": r, "load_fraction": f}
                            for r, f in mp["fit"] + mp["holdout"]]}
        write(os.path.join(d, "synth.json"), synth)
        campaign = ROOT_FROM_CASE + "/build/bench-diagnosis/" + name + "/campaign/campaign.json"
        fit = {"format": "flywheel-fit/1", "name": name + "_simple",
               "description": "The diagnosed model (d12_simple) on case " + name + "; the same free set in every case.",
               "engine": SIMPLE,
               "data": {"campaign": campaign, "points": fit_pts, "holdout": hold_pts},
               "instruments": c["instruments"], "friction": "energy_balance",
               "unmodelled_bodies": "rigid",
               "parameters": FREE,
               "solver": {"pss_max_iterations": 60},
               "options": {"threads": 2, "max_iterations": 40}}
        write(os.path.join(d, "fit.json"), fit)
        tfit = dict(fit)
        tfit["name"] = name + "_truth"
        tfit["description"] = "The truth engine of case " + name + " fitted with the same free set: its own chi2."
        tfit["engine"] = "truth.json"
        del tfit["unmodelled_bodies"]
        write(os.path.join(d, "fit_truth.json"), tfit)
        diag = {"format": "flywheel-diagnose/1", "name": name,
                "description": "Blind diagnosis of case " + name + " with the simple model.",
                "fit": "fit.json", "candidates": "all", "alpha": 0.01, "max_effects": 3,
                "holdout": hold_pts}
        write(os.path.join(d, "diagnose.json"), diag)
        entry = {"name": name, "classes": c["classes"], "strength": c["strength"], "kind": c["kind"],
                 "ci": name in CI, "map": c["map"], "points": fit_pts, "holdout": hold_pts,
                 "instruments": c["instruments"], "seed": SEEDS[name], "truth": c["note"],
                 "dir": "cases/" + name}
        if name in PARAM_TRUTH:
            entry["parameter"] = PARAM_TRUTH[name]
        manifest["cases"].append(entry)
    write(os.path.join(HERE, "cases.json"), manifest)
    print("wrote %d cases to %s" % (len(C), CASES))


if __name__ == "__main__":
    main()
