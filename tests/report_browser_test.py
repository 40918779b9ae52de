#!/usr/bin/env python3
"""The demo's HTML report rendered in a real headless browser (issue 12; a ctest test).

Runs the demo's commands (simulate, modal, fit, check, sensitivity, and a narrowed
diagnose, each with --report) into WORK, combines their JSON results with `flywheel report`, and opens every
report in Debian's headless Chromium through the DevTools protocol (over a pipe, no
network). For each report it checks that
  - the page loads with no JavaScript console error, no exception and no request that
    leaves the file (the report is self-contained);
  - every expected plot exists and has rendered marks (SVG elements of Vega's mark
    groups), with exact counts where the result fixes them;
  - the data drawn in the fit's trace plot and in the modal plot equal the JSON result's
    numbers (read back from the rendered scene graph's data), also after switching the
    selector to another block;
  - a screenshot is not blank (pixel variance).
The combined report's screenshot is written to WORK/report.png (the README's picture is
this file: tests/report_browser_test.py --screenshot docs/report.png updates it).

A machine without chromium fails this test, naming the package.
"""
import argparse
import base64
import fcntl
import io
import json
import math
import os
import select
import shutil
import subprocess
import sys
import time

SRC = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FAILURES = []


def fail(msg):
    FAILURES.append(msg)
    print("FAIL: " + msg, flush=True)


def check(cond, msg):
    if not cond:
        fail(msg)
    return cond


def run(flywheel, args, ok_codes=(0,)):
    t0 = time.time()
    p = subprocess.run([flywheel] + args, cwd=SRC, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    print(f"  flywheel {' '.join(args)}: exit {p.returncode}, {time.time() - t0:.1f} s", flush=True)
    if p.returncode not in ok_codes:
        print(p.stdout[-3000:], p.stderr[-3000:])
        raise SystemExit(f"FAIL: flywheel {args[0]} exited {p.returncode}")
    return p


class Browser:
    """Chromium's DevTools protocol over --remote-debugging-pipe (fd 3 in, fd 4 out)."""

    def __init__(self, exe, profile):
        to_browser_r, self.to_browser = os.pipe()
        self.from_browser, from_browser_w = os.pipe()
        # Chromium reads fd 3 and writes fd 4: the child's ends are moved there after the
        # fds are closed (pass_fds keeps 3 and 4), from copies above any fd in use.
        hi_r = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 100)
        hi_w = fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 100)
        os.close(to_browser_r)
        os.close(from_browser_w)
        to_browser_r, from_browser_w = hi_r, hi_w

        def setup_fds():
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe", "--no-first-run",
             "--no-default-browser-check", "--disable-extensions", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--mute-audio",
             f"--user-data-dir={profile}", "--window-size=1280,1800", "about:blank"],
            preexec_fn=setup_fds, pass_fds=(3, 4, to_browser_r, from_browser_w), stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self.buf = b""
        self.next_id = 0
        self.events = []
        self.session = None

    def send(self, method, params=None, session=True, timeout=120):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session and self.session:
            msg["sessionId"] = self.session
        os.write(self.to_browser, json.dumps(msg).encode() + b"\0")
        deadline = time.time() + timeout
        while True:
            m = self._read(deadline)
            if m is None:
                raise RuntimeError(f"no answer from chromium to {method} within {timeout} s")
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def _read(self, deadline):
        while b"\0" not in self.buf:
            left = deadline - time.time()
            if left <= 0:
                return None
            r, _, _ = select.select([self.from_browser], [], [], left)
            if not r:
                return None
            chunk = os.read(self.from_browser, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe: " +
                                   self.proc.stderr.read().decode(errors="replace")[-2000:])
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def wait_event(self, method, timeout=60):
        deadline = time.time() + timeout
        while True:
            for k, e in enumerate(self.events):
                if e.get("method") == method:
                    return self.events.pop(k)
            m = self._read(deadline)
            if m is None:
                raise RuntimeError(f"chromium sent no {method} within {timeout} s")
            self.events.append(m)

    def open_page(self):
        targets = self.send("Target.getTargets", session=False)["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self.session = self.send("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True},
                                 session=False)["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(domain + ".enable")
        self.send("Emulation.setDeviceMetricsOverride",
                  {"width": 1280, "height": 1800, "deviceScaleFactor": 1, "mobile": False})

    def evaluate(self, expr, timeout=120):
        r = self.send("Runtime.evaluate", {"expression": expr, "awaitPromise": True, "returnByValue": True},
                      timeout=timeout)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page script failed: {r['exceptionDetails']}")
        return r["result"].get("value")

    def close(self):
        try:
            self.send("Browser.close", session=False, timeout=10)
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


# Counts, per plot, the rendered items of Vega's mark groups (g.role-mark: data marks,
# never axes, legends or titles), the non-empty ones separately.
MARKS_JS = r"""
(() => {
  const out = {};
  document.querySelectorAll('figure[data-plot]').forEach(f => {
    const items = f.querySelectorAll('svg g.role-mark > *');
    let nonEmpty = 0;
    items.forEach(e => {
      const t = e.tagName.toLowerCase();
      if (t === 'path' ? (e.getAttribute('d') || '').length > 2 : t === 'text' ? e.textContent.length > 0 : true)
        nonEmpty++;
    });
    out[f.getAttribute('data-plot')] = {svg: f.querySelectorAll('svg').length, items: items.length, nonEmpty: nonEmpty,
                                        error: f.querySelector('.plot-error') ? f.textContent : ''};
  });
  return out;
})()
"""

# The data of every item of the marks of one type in a plot's scene graph (what was drawn).
# (marks named NAME in the Vega-Lite spec are NAME_marks in Vega's scene graph).
def drawn_js(plot, name):
    return ("(() => { const out = []; const walk = m => { if ((m.name || '').startsWith('%s_')) "
            "m.items.forEach(i => out.push(i.datum)); (m.items || []).forEach(i => (i.items || []).forEach(walk)); }; "
            "walk(window.flywheelReport.views['%s'].scenegraph().root); return out; })()" % (name, plot))


def load(browser, path):
    browser.events.clear()
    browser.send("Page.navigate", {"url": "file://" + os.path.abspath(path)})
    browser.wait_event("Page.loadEventFired", timeout=120)
    browser.evaluate("window.flywheelReport.ready.then(() => true)")
    time.sleep(0.3)
    browser.send("Runtime.evaluate", {"expression": "1"})   # collects events that came meanwhile
    errors, requests = [], []
    for e in browser.events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.exceptionThrown":
            errors.append("exception: " + json.dumps(p.get("exceptionDetails", {}))[:400])
        elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errors.append("console." + p["type"] + ": " + " ".join(str(a.get("value", a.get("description", "")))
                                                                  for a in p.get("args", [])))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            errors.append("log: " + p["entry"].get("text", ""))
        elif m == "Network.requestWillBeSent":
            url = p.get("request", {}).get("url", "")
            if not (url.startswith("file:") or url.startswith("data:") or url.startswith("about:")):
                requests.append(url)
    name = os.path.basename(path)
    check(not errors, f"{name}: JavaScript errors: {errors}")
    check(not requests, f"{name}: requests beyond the file (not self-contained): {requests}")
    return browser.evaluate(MARKS_JS)


def screenshot(browser, path_png, name):
    from PIL import Image, ImageStat
    browser.evaluate("window.scrollTo(0, 0); true")
    png = base64.b64decode(browser.send("Page.captureScreenshot", {"format": "png"})["data"])
    img = Image.open(io.BytesIO(png)).convert("RGB")
    var = ImageStat.Stat(img.convert("L")).var[0]
    check(var > 200, f"{name}: the screenshot is blank (grey-level variance {var:.1f}, want > 200)")
    # Not uniform over large areas either: the top half alone must vary.
    top = img.crop((0, 0, img.width, img.height // 2))
    check(ImageStat.Stat(top.convert("L")).var[0] > 200, f"{name}: the top of the screenshot is blank")
    if path_png:
        img.crop((0, 0, 1280, 1500)).quantize(colors=96, method=Image.Quantize.MEDIANCUT).save(path_png, optimize=True)
    return var


def expect_plots(name, marks, expected):
    for plot, count in expected.items():
        m = marks.get(plot)
        if not check(m is not None, f"{name}: plot {plot} is missing"):
            continue
        check(not m["error"], f"{name}: plot {plot} shows an error: {m['error'][:300]}")
        check(m["svg"] >= 1, f"{name}: plot {plot} has no SVG")
        if count is None:
            check(m["nonEmpty"] > 0, f"{name}: plot {plot} rendered no marks ({m})")
        else:
            check(m["nonEmpty"] >= count, f"{name}: plot {plot} rendered {m['nonEmpty']} marks, expected at least {count}")
    unexpected = sorted(set(marks) - set(expected))
    check(not unexpected, f"{name}: plots the test does not know (add them to its expectations): {unexpected}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flywheel", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--screenshot", help="also write the combined report's screenshot here (the README's)")
    a = ap.parse_args()
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        print("FAIL: the report's browser test needs headless Chromium: install Debian's package `chromium` "
              "(`make deps` installs it as root: apt-get install chromium)")
        return 1
    try:
        import PIL  # noqa: F401
    except ImportError:
        print("FAIL: the report's browser test needs Debian's package `python3-pil` (`make deps` installs it)")
        return 1
    fw = os.path.abspath(a.flywheel)
    W = os.path.abspath(a.work)
    shutil.rmtree(W, ignore_errors=True)
    os.makedirs(W)
    print("running the demo's commands with --report", flush=True)
    run(fw, ["simulate", "configs/d12_simple.json", "--step-deg", "5", "--out", f"{W}/simulate", "--report",
             f"{W}/simulate.html", "--json"])
    run(fw, ["modal", "configs/d12_simple.json", "--out", f"{W}/modal.json", "--report", f"{W}/modal.html"])
    run(fw, ["fit", "configs/fits/d12_testbed_simple.json", "--quiet", "--out", f"{W}/fit", "--report", f"{W}/fit.html"])
    # The failing gate (exit 1) gives the pass/fail table both kinds of rows.
    run(fw, ["check", "configs/checks/d12_testbed_simple_fails.json", "--quiet", "--out", f"{W}/check", "--report",
             f"{W}/check.html"], ok_codes=(1,))
    run(fw, ["sensitivity", "configs/d12_simple.json", "--campaign", "datasets/d12_testbed/campaign.json",
             "--perturbation-study", "--top", "10", "--out", f"{W}/sensitivity", "--report", f"{W}/sensitivity.html"])
    # The demo's diagnosis, narrowed to what a test's time allows: the S6 only, two
    # candidate classes, one forward-selection step (make demo runs the whole one).
    diag = json.load(open(f"{SRC}/configs/diagnose/d12_testbed.json"))
    diag["fit"]["engine"] = f"{SRC}/configs/d12_simple.json"
    diag["fit"]["data"]["campaign"] = f"{SRC}/datasets/d12_testbed/campaign.json"
    diag["fit"]["instruments"] = ["s6"]
    diag["candidates"] = ["driveline", "sensor_offset"]
    diag["max_effects"] = 1
    json.dump(diag, open(f"{W}/diagnose.json", "w"), indent=1)
    run(fw, ["diagnose", f"{W}/diagnose.json", "--quiet", "--out", f"{W}/diagnose", "--report", f"{W}/diagnose.html"])
    results = [f"{W}/simulate.json", f"{W}/modal.json", f"{W}/fit/fit.json", f"{W}/check/check.json",
               f"{W}/sensitivity/sensitivity.json", f"{W}/diagnose/diagnosis.json"]
    t0 = time.time()
    run(fw, ["report"] + results + ["--out", f"{W}/report.html"])
    dt = time.time() - t0
    size = os.path.getsize(f"{W}/report.html")
    print(f"combined report: {size / 1e6:.2f} MB, {dt:.2f} s")

    J = {os.path.basename(os.path.dirname(r)) if "/" in r[len(W) + 1:] else os.path.basename(r): json.load(open(r))
         for r in results}
    sim, modal, fit = J["simulate.json"], J["modal.json"], J["fit"]
    sens, diag, chk = J["sensitivity"], J["diagnose"], J["check"]
    n_est = len(fit["estimates"])
    ok_blocks = [b for b in fit["blocks"] if b["ok"]]
    n_modes = sum(1 for m in modal["damped_modes"] if m["natural_hz"] > 0 and m["damping_ratio"] is not None)
    exp = {
        "sim-speed": len(sim["trace"]["theta_deg"]) // 2, "sim-orders": 24, "sim-torques": len(sim["trace"]["elements"]),
        "modal-frequencies": n_modes, "modal-shapes": len(modal["undamped_modes"]),
        "fit-trace": ok_blocks[0]["samples"], "fit-orders": len(ok_blocks[0]["residual_orders"]),
        "fit-order-map": len(ok_blocks) * len(ok_blocks[0]["residual_orders"]), "fit-correlation": n_est * n_est,
        "fit-singular": len(fit["singular_values"]), "fit-cost": len(fit["cost_history"]),
        "sens-ranked": 15, "sens-heatmap": len(sens["points"][0]["sensitivities"]) * len(sens["points"][0]["orders"]),
        "sens-perturbation": 2 * len(sens["perturbation_study"]["cases"][0]["linear"]["orders"]),
        "diag-gap-map": len(diag["steps"][0]["cells"]), "diag-shrinkage": None, "diag-candidates": None,
    }
    per_command = {
        "simulate.html": [k for k in exp if k.startswith("sim-")],
        "modal.html": [k for k in exp if k.startswith("modal-")],
        "fit.html": [k for k in exp if k.startswith("fit-")],
        "check.html": [k for k in exp if k.startswith("fit-")],   # the check's fit, below its table
        "sensitivity.html": [k for k in exp if k.startswith("sens-")],
        "diagnose.html": [k for k in exp if k.startswith("diag-")],
    }
    browser = Browser(exe, f"{W}/chromium-profile")
    try:
        browser.open_page()
        marks = load(browser, f"{W}/report.html")
        print("marks per plot:", json.dumps({k: v["nonEmpty"] for k, v in marks.items()}), flush=True)
        expect_plots("report.html", marks, exp)
        # The pass/fail table: one row per outcome of check.json.
        rows = browser.evaluate("Array.from(document.querySelectorAll('#check-outcomes tr')).slice(1)"
                                ".map(r => Array.from(r.cells).map(c => c.textContent))")
        check([r[0] for r in rows] == [o["name"] for o in chk["outcomes"]], "report.html: the check table's rows "
              "are not check.json's outcomes")
        check([r[1] for r in rows] == ["PASS" if o["passed"] else "FAIL" for o in chk["outcomes"]],
              "report.html: the check table's PASS/FAIL do not match check.json")
        check("FAIL" in [r[1] for r in rows] and "PASS" in [r[1] for r in rows],
              "report.html: the failing gate should show both PASS and FAIL rows")
        head = browser.evaluate("document.getElementById('provenance').textContent")
        for want in ("flywheel report", "configs/fits/d12_testbed_simple.json", "datasets/d12_testbed/campaign.json",
                     "project version", "flywheel 0."):
            check(want in head, f"report.html: the header does not state {want!r}: {head[:500]}")

        # The drawn data equal the JSON result's numbers: the fit's first block ...
        def trace_matches(block, what):
            drawn = browser.evaluate(drawn_js("fit-trace", "measured"))
            got = sorted((d["theta_deg"], d["measured_rpm"]) for d in drawn)
            want = sorted(zip(block["trace"]["theta_deg"], block["trace"]["measured_rpm"]))
            check(len(got) == block["samples"] and got == want,
                  f"report.html: the fit trace's drawn points ({what}) differ from fit.json's "
                  f"({len(got)} drawn, {len(want)} in the JSON; first drawn {got[:2]}, first in the JSON {want[:2]})")
            sims = sorted((d["theta_deg"], d["simulated_rpm"]) for d in drawn)
            check(sims == sorted(zip(block["trace"]["theta_deg"], block["trace"]["simulated_rpm"])),
                  f"report.html: the fit trace's simulated speeds ({what}) differ from fit.json's")
        trace_matches(ok_blocks[0], "first block")
        # ... and another block through the selector.
        other = ok_blocks[-1]
        label = other["point"] + " / " + other["instrument"] + (" (held out)" if other["holdout"] else "")
        browser.evaluate("window.flywheelReport.views['fit-trace'].signal('sel', %s).runAsync().then(() => true)"
                         % json.dumps(label))
        trace_matches(other, "selector at " + label)
        # The modal plot's points are modal.json's natural frequencies and damping ratios.
        drawn = browser.evaluate(drawn_js("modal-frequencies", "modes"))
        got = sorted((d["natural_hz"], d["zeta"]) for d in drawn)
        want = sorted((m["natural_hz"], m["damping_ratio"]) for m in modal["damped_modes"]
                      if m["natural_hz"] > 0 and m["damping_ratio"] is not None)
        check(got == want, f"report.html: modal points drawn {got[:3]} differ from modal.json {want[:3]}")
        # Simulate's peak-to-peak and mean are stated in its title.
        title = [p for p in browser.evaluate("Array.from(document.querySelectorAll('figcaption b')).map(b => b.textContent)")
                 if p.startswith("Encoder")]
        check(bool(title) and f"{sim['speed_peak_to_peak_rpm']:.3f}" in title[0],
              f"report.html: the speed plot's title lacks the peak-to-peak {sim['speed_peak_to_peak_rpm']:.3f}: {title}")
        var = screenshot(browser, f"{W}/report.png", "report.html")
        print(f"screenshot variance {var:.0f}")
        if a.screenshot:
            shutil.copyfile(f"{W}/report.png", a.screenshot)
        for page, plots in per_command.items():
            m = load(browser, f"{W}/{page}")
            expect_plots(page, m, {k: exp[k] for k in plots})
            screenshot(browser, None, page)
        check(size < 10e6, f"report.html is {size / 1e6:.1f} MB (limit 10 MB)")
    finally:
        browser.close()
    if FAILURES:
        print(f"{len(FAILURES)} failure(s)")
        return 1
    print("report browser test: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
