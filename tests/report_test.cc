// HTML reports (issue 12): the JSON result -> Vega-Lite spec conversion (report/plot_specs.h)
// and the page around it (report/html_report.h). The rendering itself is checked in a real
// browser by tests/report_browser_test.py.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <filesystem>

#include "io/errors.h"
#include "report/html_report.h"
#include "report/plot_specs.h"
#include "test_utilities.h"

namespace {

using flywheel::report::Plot;
using flywheel::report::Section;
using nlohmann::json;
using namespace flywheel_test;

const Plot& Find(const Section& s, const std::string& id) {
  for (const Plot& p : s.plots)
    if (p.id == id) return p;
  throw std::runtime_error("no plot " + id);
}

// Two blocks, each with a 12-sample trace; orders 0.5..3.
json SmallFit() {
  json j = {{"format", "flywheel-fit-result/1"},
            {"fit", "tiny"},
            {"config", "configs/fits/tiny.json"},
            {"campaign", "datasets/tiny/campaign.json"},
            {"engine", "toy"},
            {"termination", "CONVERGENCE"},
            {"message", "ok"},
            {"iterations", 3},
            {"initial_cost", 100.0},
            {"final_cost", 5.0},
            {"sigma2_hat", 0.4},
            {"dof", 20},
            {"misfit", false},
            {"covariance_ok", true},
            {"warnings", json::array()},
            {"singular_values", {30.0, 2.0, 1e-9}},
            {"undetermined", {"x0 - x1"}},
            {"cost_history", {100.0, 20.0, 20.0, 5.0}},
            {"step_accepted", {true, true, false, true}}};
  j["estimates"] = json::array();
  for (int k = 0; k < 3; ++k)
    j["estimates"].push_back({{"name", "p" + std::to_string(k)},
                              {"point", ""},
                              {"unit", "-"},
                              {"initial", 1.0},
                              {"value", 1.0 + k},
                              {"sd_value", 0.1},
                              {"ci95", {0.8 + k, 1.2 + k}},
                              {"at_bound", k == 2 ? "upper" : ""},
                              {"prior", false}});
  j["correlation"] = {{1.0, 0.5, 0.0}, {0.5, 1.0, -0.9}, {0.0, -0.9, 1.0}};
  j["blocks"] = json::array();
  for (int b = 0; b < 2; ++b) {
    json t = {{"theta_deg", json::array()},
              {"measured_rpm", json::array()},
              {"simulated_rpm", json::array()},
              {"sigma_rpm", json::array()},
              {"residual_rpm", json::array()}};
    for (int k = 0; k < 12; ++k) {
      t["theta_deg"].push_back(30.0 + 60.0 * k);
      t["measured_rpm"].push_back(1500.0 + b + 0.1 * k);
      t["simulated_rpm"].push_back(1500.0 + b + 0.1 * k + 0.01);
      t["sigma_rpm"].push_back(0.5);
      t["residual_rpm"].push_back(-0.01);
    }
    j["blocks"].push_back({{"point", "p" + std::to_string(b)},
                           {"instrument", "s6"},
                           {"holdout", b == 1},
                           {"ok", true},
                           {"samples", 12},
                           {"residual_orders", {0.5, 1.0, 1.5, 2.0, 2.5, 3.0}},
                           {"residual_order_amplitude_rpm", {0.1, 0.2, 0.3, 0.4, 0.5, 0.6}},
                           {"trace", t}});
  }
  return j;
}

TEST(Report, FitSpecsCarryTheResultsNumbers) {
  const json j = SmallFit();
  const Section s = flywheel::report::FitSection(j, "fit.json");
  // Every plot of the issue's fit row.
  for (const char* id : {"fit-trace", "fit-orders", "fit-order-map", "fit-correlation", "fit-singular", "fit-cost"})
    EXPECT_NO_THROW(Find(s, id)) << id;
  // The trace plot: one selector over both blocks, data = every sample, band = measured ± 2σ.
  const json& tr = Find(s, "fit-trace").spec;
  ASSERT_EQ(tr["params"].size(), 1u);
  EXPECT_EQ(tr["params"][0]["name"], "sel");
  EXPECT_EQ(tr["params"][0]["value"], "p0 / s6");
  EXPECT_EQ(tr["params"][0]["bind"]["options"], json({"p0 / s6", "p1 / s6 (held out)"}));
  // One row per block, its samples as arrays the chart flattens after the selector's filter.
  const json& v = tr["data"]["values"];
  ASSERT_EQ(v.size(), 2u);
  for (size_t b = 0; b < v.size(); ++b) {
    const json& blk = j["blocks"][b]["trace"];
    for (const char* k : {"theta_deg", "measured_rpm", "simulated_rpm", "sigma_rpm", "residual_rpm"})
      EXPECT_EQ(v[b][k], blk[k]) << k;
  }
  EXPECT_EQ(v[1]["block"], "p1 / s6 (held out)");
  EXPECT_EQ(tr["transform"][0]["filter"], "datum['block'] === sel");
  EXPECT_EQ(tr["transform"][1]["flatten"].size(), 5u);
  // The band: measured ± 2σ.
  EXPECT_EQ(tr["transform"][2]["calculate"], "datum.measured_rpm - 2 * datum.sigma_rpm");
  EXPECT_EQ(tr["transform"][3]["calculate"], "datum.measured_rpm + 2 * datum.sigma_rpm");
  // Axis titles in the project's units.
  EXPECT_EQ(tr["vconcat"][0]["layer"][0]["encoding"]["x"]["title"], "crank angle [deg]");
  EXPECT_EQ(tr["vconcat"][0]["layer"][0]["encoding"]["y"]["title"], "speed [rpm]");
  EXPECT_EQ(tr["vconcat"][1]["layer"][1]["encoding"]["y"]["title"], "residual [rpm]");
  // χ² per cell: (A / unit)² with unit = σ_rms √(2/N) = 0.5·√(2/12).
  const double unit = 0.5 * std::sqrt(2.0 / 12.0);
  EXPECT_DOUBLE_EQ(flywheel::report::OrderNoiseUnit(std::vector<double>(12, 0.5)), unit);
  const json& cells = Find(s, "fit-order-map").spec["data"]["values"];
  ASSERT_EQ(cells.size(), 12u);
  EXPECT_NEAR(cells[3]["chi2"].get<double>(), std::pow(0.4 / unit, 2), 1e-12);
  EXPECT_EQ(Find(s, "fit-order-map").spec["encoding"]["x"]["title"], "order [periods per revolution]");
  // Correlation: n² cells, with the matrix's values at their names.
  const json& corr = Find(s, "fit-correlation").spec["data"]["values"];
  ASSERT_EQ(corr.size(), 9u);
  EXPECT_EQ(corr[5], json({{"a", "p1"}, {"b", "p2"}, {"r", -0.9}}));
  // Singular values named with the undetermined combination; cost per iteration with rejected steps.
  EXPECT_NE(Find(s, "fit-singular").spec["title"]["subtitle"].get<std::string>().find("x0 - x1"), std::string::npos);
  const json& cost = Find(s, "fit-cost").spec["data"]["values"];
  ASSERT_EQ(cost.size(), 4u);
  EXPECT_EQ(cost[2]["step"], "rejected");
  EXPECT_EQ(cost[3]["cost"], 5.0);
  // The parameter table flags the bound, and the section warns about it.
  ASSERT_FALSE(s.tables.empty());
  EXPECT_EQ(s.tables[0].rows.size(), 3u);
  EXPECT_EQ(s.tables[0].row_class[2], "bad");
  EXPECT_EQ(s.tables[0].rows[2][6], "[2.8, 3.2]");
  // Config and campaign are stated.
  bool cfg = false, camp = false;
  for (const auto& [k, val] : s.facts) {
    cfg |= k == "config" && val == "configs/fits/tiny.json";
    camp |= k == "campaign" && val == "datasets/tiny/campaign.json";
  }
  EXPECT_TRUE(cfg && camp);
}

TEST(Report, SimulateOrdersAreTheTracesOrders) {
  // A trace of mean 1500 rpm with a 2 rpm order-3 and a 0.5 rpm order-1.5 component, 5° grid.
  json t = {{"encoder_mass", "flywheel"},
            {"theta_deg", json::array()},
            {"speed_rpm", json::array()},
            {"elements", {{"shaft", {{"torque_Nm", json::array()}}}}}};
  for (int k = 0; k < 144; ++k) {
    const double th = 5.0 * k * M_PI / 180.0;
    t["theta_deg"].push_back(5.0 * k);
    t["speed_rpm"].push_back(1500.0 + 2.0 * std::cos(3.0 * th) + 0.5 * std::sin(1.5 * th));
    t["elements"]["shaft"]["torque_Nm"].push_back(100.0 * std::cos(3.0 * th));
  }
  const json j = {
      {"format", "flywheel-simulation/1"},
      {"engine", "toy"},
      {"mean_speed_rpm", 1500.0},
      {"speed_peak_to_peak_rpm", 4.2},
      {"operating_point", {{"name", "op"}, {"speed_rpm", 1500.0}, {"load_torque_Nm", 10.0}, {"balance", "friction"}}},
      {"trace", t}};
  const Section s = flywheel::report::SimulateSection(j, "sim.json");
  const json& o = Find(s, "sim-orders").spec["data"]["values"];
  ASSERT_EQ(o.size(), 24u);  // 0.5 .. 12
  EXPECT_EQ(o[5]["order"], 3.0);
  EXPECT_NEAR(o[5]["amplitude_rpm"].get<double>(), 2.0, 1e-9);
  EXPECT_NEAR(o[2]["amplitude_rpm"].get<double>(), 0.5, 1e-9);
  EXPECT_NEAR(o[0]["amplitude_rpm"].get<double>(), 0.0, 1e-9);
  const std::string title = Find(s, "sim-speed").title;
  EXPECT_NE(title.find("peak-to-peak 4.200 rpm"), std::string::npos) << title;
  EXPECT_NE(title.find("mean 1500.00 rpm"), std::string::npos) << title;
  EXPECT_EQ(Find(s, "sim-torques").spec["data"]["values"].size(), 144u);
  EXPECT_EQ(Find(s, "sim-torques").spec["encoding"]["y"]["title"], "torque [N m]");
}

TEST(Report, ModalSpecsSkipTheRigidMode) {
  const json j = {{"format", "flywheel-modal/1"},
                  {"engine", "toy"},
                  {"masses", {"a", "b"}},
                  {"undamped_modes",
                   {{{"frequency_hz", 0.0}, {"shape", {1.0, 1.0}}}, {{"frequency_hz", 40.0}, {"shape", {1.0, -0.5}}}}},
                  {"damped_modes",
                   {{{"frequency_hz", 0.0}, {"natural_hz", 0.0}, {"damping_ratio", nullptr}},
                    {{"frequency_hz", 39.9}, {"natural_hz", 40.0}, {"damping_ratio", 0.05}}}}};
  const Section s = flywheel::report::ModalSection(j, "modal.json");
  const json& f = Find(s, "modal-frequencies").spec["data"]["values"];
  ASSERT_EQ(f.size(), 1u);
  EXPECT_EQ(f[0]["natural_hz"], 40.0);
  EXPECT_EQ(f[0]["zeta"], 0.05);
  EXPECT_EQ(Find(s, "modal-frequencies").spec["layer"][0]["encoding"]["x"]["title"], "natural frequency [Hz]");
  EXPECT_EQ(Find(s, "modal-shapes").spec["data"]["values"].size(), 4u);
}

TEST(Report, BadResultsNameFileAndKey) {
  try {
    flywheel::report::BuildSection(json{{"format", "flywheel-nothing/1"}}, "x.json");
    FAIL() << "no error";
  } catch (const flywheel::InputError& e) {
    EXPECT_EQ(e.file(), "x.json");
    EXPECT_EQ(e.path(), "format");
  }
  json j = SmallFit();
  j["blocks"][1]["trace"]["measured_rpm"].erase(0);
  try {
    flywheel::report::FitSection(j, "fit.json");
    FAIL() << "no error";
  } catch (const flywheel::InputError& e) {
    EXPECT_EQ(e.file(), "fit.json");
    EXPECT_NE(e.path().find("blocks[1].trace"), std::string::npos) << e.path();
  }
  j = SmallFit();
  j["blocks"][0].erase("trace");
  EXPECT_THROW(flywheel::report::FitSection(j, "fit.json"), flywheel::InputError);
}

TEST(Report, PageInlinesLibraryAndEscapesData) {
  json j = SmallFit();
  j["fit"] = "a</script><b>";
  const Section s = flywheel::report::FitSection(j, "fit.json");
  const std::string html = flywheel::report::RenderHtml({s}, {"flywheel report fit.json --out r.html", {"fit.json"}});
  // No external resource: no script, stylesheet or image loaded from elsewhere.
  for (const char* ext : {"<script src", "<link", "<img", "<iframe", "href=\"http", "src=\"http"})
    EXPECT_EQ(html.find(ext), std::string::npos) << ext;
  // The library is inlined (its bytes, with its version named), and the data cannot end a script early.
  EXPECT_GT(html.size(), flywheel::report::LibraryBytes());
  EXPECT_NE(html.find(std::string("Vega ") + flywheel::report::VegaVersion()), std::string::npos);
  EXPECT_EQ(html.find("a</script><b>"), std::string::npos);
  EXPECT_NE(html.find("a&lt;/script&gt;&lt;b&gt;"), std::string::npos);
  EXPECT_NE(html.find("flywheel report fit.json --out r.html"), std::string::npos);
  EXPECT_NE(html.find(std::string("flywheel ") + flywheel::report::ProjectVersion()), std::string::npos);
  // Two plots with one id are refused.
  EXPECT_THROW(flywheel::report::RenderHtml({s, s}, {"x", {}}), std::invalid_argument);
}

// Issue 12's scale: a fit of 20 points x 2 instruments (720 samples per block, the Rotec's
// 1° grid) gives a report below 10 MB, built in under 2 s, with one selector of 40 blocks.
TEST(Report, LargeCampaignStaysSmallAndFast) {
  json j = SmallFit();
  json block = j["blocks"][0];
  json t = {{"theta_deg", json::array()},
            {"measured_rpm", json::array()},
            {"simulated_rpm", json::array()},
            {"sigma_rpm", json::array()},
            {"residual_rpm", json::array()}};
  for (int k = 0; k < 720; ++k) {
    const double th = k + 0.5, w = 1500.0 + 3.0 * std::sin(3.0 * th * M_PI / 180.0) + 1e-3 * std::sin(1.7 * k);
    t["theta_deg"].push_back(th);
    t["measured_rpm"].push_back(w);
    t["simulated_rpm"].push_back(w + 0.0123456789 * std::cos(0.3 * k));
    t["sigma_rpm"].push_back(0.0312345678);
    t["residual_rpm"].push_back(-0.0123456789 * std::cos(0.3 * k));
  }
  block["trace"] = t;
  block["samples"] = 720;
  std::vector<double> orders, amps;
  for (int k = 1; k <= 24; ++k) orders.push_back(0.5 * k), amps.push_back(0.01 * k + 1e-5 * k * k);
  block["residual_orders"] = orders;
  block["residual_order_amplitude_rpm"] = amps;
  j["blocks"] = json::array();
  for (int p = 0; p < 20; ++p)
    for (const char* ins : {"s6", "rotec"}) {
      block["point"] = "point_" + std::to_string(p);
      block["instrument"] = ins;
      j["blocks"].push_back(block);
    }
  // 40 parameters: 20 per-point offsets and 20 shared.
  j["estimates"] = json::array();
  j["correlation"] = json::array();
  for (int k = 0; k < 40; ++k) {
    j["estimates"].push_back({{"name", "param_" + std::to_string(k)},
                              {"point", ""},
                              {"unit", "-"},
                              {"initial", 1.0},
                              {"value", 1.0},
                              {"sd_value", 0.1},
                              {"ci95", {0.9, 1.1}},
                              {"at_bound", ""},
                              {"prior", false}});
    json row = json::array();
    for (int i = 0; i < 40; ++i) row.push_back(i == k ? 1.0 : 0.1234567 * std::sin(i + k));
    j["correlation"].push_back(row);
  }
  j["singular_values"] = std::vector<double>(40, 1.2345);
  const std::string path =
      (std::filesystem::temp_directory_path() / ("flywheel_large_fit_" + std::to_string(::getpid()) + ".json"))
          .string();
  const std::string out = path + ".html";
  {
    std::ofstream f(path);
    f << j.dump(1);
  }
  const auto t0 = std::chrono::steady_clock::now();
  const CliResult r = RunFlywheel("report " + Q(path) + " --out " + Q(out));
  const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.code, 0) << r.err;
  const auto size = std::filesystem::file_size(out);
  EXPECT_LT(size, 10u * 1000 * 1000) << "bytes";
#if defined(__SANITIZE_ADDRESS__)
  (void)dt;  // the time bound holds for the optimised build; ASan (make sanitize) runs it 2-10x slower
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
  (void)dt;
#else
  EXPECT_LT(dt, 2.0) << "seconds, the whole command";
#endif
#else
  EXPECT_LT(dt, 2.0) << "seconds, the whole command";
#endif
  // One trace chart with a selector of all 40 blocks, not 40 charts.
  const std::string html = ReadText(out);
  size_t figures = 0;
  for (size_t at = html.find("<figure"); at != std::string::npos; at = html.find("<figure", at + 1)) ++figures;
  EXPECT_EQ(figures, 6u);
  const Section s = flywheel::report::FitSection(j, path);
  EXPECT_EQ(Find(s, "fit-trace").spec["params"][0]["bind"]["options"].size(), 40u);
  std::filesystem::remove(path);
  std::filesystem::remove(out);
  std::printf("20 points x 2 instruments: report %.2f MB in %.2f s\n", size / 1e6, dt);
}

TEST(Report, CliRefusesBadInputAndWritesNothing) {
  const std::string dir =
      (std::filesystem::temp_directory_path() / ("flywheel_report_cli_" + std::to_string(::getpid()))).string();
  std::filesystem::create_directories(dir);
  const std::string bad = dir + "/bad.json", out = dir + "/r.html";
  {
    std::ofstream f(bad);
    f << R"({"format": "flywheel-fit-result/1", "fit": "x", "engine": "e"})";
  }
  CliResult r = RunFlywheel("report " + Q(bad) + " --out " + Q(out));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("bad.json"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("expected a required"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(out));
  // The output may not be an input, and needs --out.
  r = RunFlywheel("report " + Q(bad) + " --out " + Q(bad));
  EXPECT_EQ(r.code, 2);
  r = RunFlywheel("report " + Q(bad));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("--out"), std::string::npos) << r.err;
  std::filesystem::remove_all(dir);
}

}  // namespace
