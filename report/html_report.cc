#include "report/html_report.h"

#include <ctime>
#include <set>
#include <sstream>
#include <stdexcept>

#include "io/paths.h"

namespace flywheel::report {

// report_library.cc, generated at build time from the files `make deps` installs.
extern const char kVegaJs[];
extern const std::size_t kVegaJs_size;
extern const char kVegaLiteJs[];
extern const std::size_t kVegaLiteJs_size;

const char* ProjectVersion() {
  return FLYWHEEL_VERSION;
}
const char* VegaVersion() {
  return FLYWHEEL_VEGA_VERSION;
}
const char* VegaLiteVersion() {
  return FLYWHEEL_VEGA_LITE_VERSION;
}
std::size_t LibraryBytes() {
  return kVegaJs_size + kVegaLiteJs_size;
}

namespace {

std::string Esc(const std::string& s) {
  std::string o;
  o.reserve(s.size());
  for (char c : s) {
    switch (c) {
      case '<':
        o += "&lt;";
        break;
      case '>':
        o += "&gt;";
        break;
      case '&':
        o += "&amp;";
        break;
      case '"':
        o += "&quot;";
        break;
      default:
        o += c;
    }
  }
  return o;
}

// JSON inside <script type="application/json">: "</" would end the element.
std::string ScriptJson(const nlohmann::json& j) {
  const std::string s = j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string o;
  o.reserve(s.size());
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '<' && i + 1 < s.size() && s[i + 1] == '/') {
      o += "<\\/";
      ++i;
    } else {
      o += s[i];
    }
  }
  return o;
}

const char* kStyle = R"(
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:0;color:#222;background:#fff}
header{background:#f3f5f8;border-bottom:1px solid #d8dde5;padding:14px 24px}
header h1{margin:0 0 8px 0;font-size:20px}
main{padding:8px 24px 40px 24px;max-width:1100px}
table{border-collapse:collapse;font-size:13px;margin:6px 0 14px 0}
td,th{border:1px solid #d8dde5;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f3f5f8}
table.facts td:first-child{font-weight:600;white-space:nowrap}
tr.bad td{background:#fde8e8}
section{border-top:2px solid #4c78a8;margin-top:26px}
section h2{font-size:18px;margin:10px 0}
figure.plot{margin:14px 0 22px 0}
figcaption{font-size:12px;color:#555;margin-top:4px;max-width:900px}
.warnings li{color:#a33}
nav a{margin-right:14px;font-size:13px}
.plot-error{color:#a33;font-weight:600}
)";

// Renders every spec with Vega-Lite -> Vega (SVG renderer). Errors go to the console and
// into the plot's place on the page; window.flywheelReport says when all are drawn.
const char* kRender = R"(
(function () {
  var specs = JSON.parse(document.getElementById('flywheel-specs').textContent);
  var views = {}, done = [];
  Object.keys(specs).forEach(function (id) {
    var el = document.querySelector('figure[data-plot="' + id + '"] .view');
    function fail(e) {
      console.error('flywheel report: plot ' + id + ' failed: ' + (e && e.message ? e.message : e));
      el.innerHTML = '';
      var p = document.createElement('p');
      p.className = 'plot-error';
      p.textContent = 'this plot could not be drawn: ' + (e && e.message ? e.message : e);
      el.appendChild(p);
    }
    try {
      var vg = vegaLite.compile(specs[id]).spec;
      var view = new vega.View(vega.parse(vg), {renderer: 'svg', container: el, hover: true});
      views[id] = view;
      done.push(view.runAsync().catch(fail));
    } catch (e) {
      fail(e);
    }
  });
  window.flywheelReport = {views: views, specs: specs,
                           ready: Promise.all(done).then(function () { document.body.setAttribute('data-rendered', 'yes'); })};
})();
)";

}  // namespace

std::string CommandLine(int argc, char** argv, const std::string& program) {
  std::string s = program;
  for (int i = 0; i < argc; ++i) {
    const std::string a = argv[i];
    const bool plain = !a.empty() && a.find_first_of(" \t'\"$\\;&|<>*?()") == std::string::npos;
    if (plain) {
      s += " " + a;
    } else {
      std::string q = "'";
      for (char c : a) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
      s += " " + q + "'";
    }
  }
  return s;
}

std::string RenderHtml(const std::vector<Section>& sections, const Provenance& prov) {
  nlohmann::json specs = nlohmann::json::object();
  std::set<std::string> ids;
  for (const Section& s : sections) {
    for (const Plot& p : s.plots) {
      if (!ids.insert(p.id).second) throw std::invalid_argument("two plots with the id " + p.id);
      specs[p.id] = p.spec;
    }
    for (const Table& t : s.tables)
      if (!ids.insert(t.id).second) throw std::invalid_argument("two tables with the id " + t.id);
  }
  std::ostringstream o;
  std::string title = "flywheel report";
  if (sections.size() == 1) title += ": " + sections.front().title;
  o << "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>" << Esc(title)
    << "</title>\n<meta name=\"generator\" content=\"flywheel " << ProjectVersion() << "\">\n<style>" << kStyle
    << "</style>\n";
  o << "<!-- Vega " << VegaVersion() << " (BSD-3-Clause, https://github.com/vega/vega), inlined -->\n<script>";
  o.write(kVegaJs, static_cast<std::streamsize>(kVegaJs_size));
  o << "</script>\n<!-- Vega-Lite " << VegaLiteVersion()
    << " (BSD-3-Clause, https://github.com/vega/vega-lite), inlined -->\n<script>";
  o.write(kVegaLiteJs, static_cast<std::streamsize>(kVegaLiteJs_size));
  o << "</script>\n</head>\n<body>\n<header>\n<h1>" << Esc(title)
    << "</h1>\n<table class=\"facts\" id=\"provenance\">\n";
  o << "<tr><td>made by</td><td><code>" << Esc(prov.command) << "</code></td></tr>\n";
  o << "<tr><td>project version</td><td>flywheel " << ProjectVersion() << " (plots: Vega " << VegaVersion()
    << ", Vega-Lite " << VegaLiteVersion() << ")</td></tr>\n";
  for (const Section& s : sections) {
    std::string what;
    for (const auto& [k, v] : s.facts)
      if (k == "result of" || k == "config" || k == "campaign" || k == "fit config")
        what += (what.empty() ? "" : "; ") + k + " " + v;
    o << "<tr><td>" << Esc(s.kind) << "</td><td>" << Esc(what) << (s.file.empty() ? "" : " — read from " + Esc(s.file))
      << "</td></tr>\n";
  }
  o << "</table>\n<nav>";
  for (size_t k = 0; k < sections.size(); ++k)
    o << "<a href=\"#section-" << k << "\">" << Esc(sections[k].title) << "</a>";
  o << "</nav>\n</header>\n<main>\n";
  for (size_t k = 0; k < sections.size(); ++k) {
    const Section& s = sections[k];
    o << "<section id=\"section-" << k << "\" data-kind=\"" << Esc(s.kind) << "\">\n<h2>" << Esc(s.title) << "</h2>\n";
    o << "<table class=\"facts\">\n";
    for (const auto& [key, v] : s.facts) o << "<tr><td>" << Esc(key) << "</td><td>" << Esc(v) << "</td></tr>\n";
    o << "</table>\n";
    if (!s.warnings.empty()) {
      o << "<ul class=\"warnings\">\n";
      for (const auto& w : s.warnings) o << "<li>" << Esc(w) << "</li>\n";
      o << "</ul>\n";
    }
    for (const Plot& p : s.plots) {
      o << "<figure class=\"plot\" data-plot=\"" << Esc(p.id) << "\">\n<div class=\"view\"></div>\n";
      o << "<figcaption><b>" << Esc(p.title) << "</b>" << (p.caption.empty() ? "" : ". " + Esc(p.caption))
        << "</figcaption>\n</figure>\n";
    }
    for (const Table& t : s.tables) {
      o << "<h3>" << Esc(t.title) << "</h3>\n<table class=\"data\" id=\"" << Esc(t.id) << "\">\n<tr>";
      for (const auto& h : t.header) o << "<th>" << Esc(h) << "</th>";
      o << "</tr>\n";
      for (size_t r = 0; r < t.rows.size(); ++r) {
        const std::string cls = r < t.row_class.size() ? t.row_class[r] : "";
        o << (cls.empty() ? "<tr>" : "<tr class=\"" + Esc(cls) + "\">");
        for (const auto& c : t.rows[r]) o << "<td>" << Esc(c) << "</td>";
        o << "</tr>\n";
      }
      o << "</table>\n";
    }
    o << "</section>\n";
  }
  o << "</main>\n<script type=\"application/json\" id=\"flywheel-specs\">" << ScriptJson(specs) << "</script>\n";
  o << "<script>" << kRender << "</script>\n</body>\n</html>\n";
  return o.str();
}

void WriteReport(const std::string& path, const std::vector<Section>& sections, const Provenance& prov) {
  WriteFileAtomic(path, RenderHtml(sections, prov));
}

}  // namespace flywheel::report
