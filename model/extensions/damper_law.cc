#include "model/extensions/damper_law.h"

#include <algorithm>
#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

namespace {
int ElementOr(EngineModel* m, const std::string& target) {
  if (target.empty()) {
    for (size_t e = 0; e < m->elements.size(); ++e)
      if (m->elements[e].law == ElementLaw::kLinear) return static_cast<int>(e);
    throw std::invalid_argument("no element with a linear law");
  }
  for (size_t e = 0; e < m->elements.size(); ++e)
    if (m->elements[e].name == target) return static_cast<int>(e);
  throw std::invalid_argument("no element '" + target + "'");
}

void SetWithin(ParameterRegistry* reg, int idx, double v) {
  ParameterInfo& info = reg->mutable_info(idx);
  if (!(v >= info.lower && v <= info.upper))
    throw std::invalid_argument("a value within [" + std::to_string(info.lower) + ", " + std::to_string(info.upper) +
                                "] (bounds of " + info.name + ")");
  info.default_value = v;
}
}  // namespace

void MakeStiffnessNullable(EngineModel* m, int element) {
  ParameterInfo& info = m->registry.mutable_info(m->elements[element].stiffness);
  if (info.param != Parametrisation::kLog) return;
  info.param = Parametrisation::kLinear;
  info.has_null = true;
  info.null_value = 0.0;
  info.lower = 0.0;
  info.scale = std::max(info.scale, 1e4);
}

void SetNonlinearDamperLaw(EngineModel* m, int e, const NonlinearDamperSpec& s) {
  ParameterRegistry& reg = m->registry;
  Element& el = m->elements.at(e);
  el.law = ElementLaw::kNonlinearDamper;
  if (s.k1) {
    if (*s.k1 == 0.0) MakeStiffnessNullable(m, e);
    SetWithin(&reg, el.stiffness, *s.k1);
  }
  if (s.c1) SetWithin(&reg, el.damping, *s.c1);
  el.eps_angle = s.eps_angle;
  el.eps_speed = s.eps_speed;
  el.k2 = reg.Add(LinearEntry("element." + el.name + ".k2", "N m rad^-1/2", s.k2, 0.0, 1e7, std::max(s.k2, 1000.0),
                              "square-root stiffness of " + el.name + " (eq. 4.1)"));
  el.c2 = reg.Add(LinearEntry("element." + el.name + ".c2", "N m s^2/rad^2", s.c2, 0.0, 1e5, std::max(s.c2, 10.0),
                              "quadratic damping of " + el.name + " (eq. 4.1)"));
}

void SetStagedLaw(EngineModel* m, int e, const StagedLawSpec& s) {
  Element& el = m->elements.at(e);
  StageCurve c;
  c.Build(s.deflection, s.torque, s.linearise_at_torque);
  el.law = ElementLaw::kStaged;
  el.curve = static_cast<int>(m->curves.size());
  m->curves.push_back(c);
  el.curve_gain = m->registry.Add(LinearEntry("element." + el.name + ".curve_gain", "-", 0.0, -0.9, 10.0, 0.01,
                                              "relative change of the stage curve of " + el.name));
}

FamilyInfo NonlinearDamperFamily::Info() {
  FamilyInfo f;
  f.name = "nonlinear_damper";
  f.config = "element \"law\": {\"type\": \"nonlinear_damper\", ...} or a preset file";
  f.applies_to = "any element";
  f.parameters = "element.<e>.k2 [N m rad^-1/2], element.<e>.c2 [N m s^2 rad^-2]";
  f.null = "k2 = c2 = 0 (the linear element)";
  f.doc = "the torsional damper's law, thesis eq. 4.1, made odd and smooth";
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    const int e = ElementOr(m, target);
    SetNonlinearDamperLaw(m, e, NonlinearDamperSpec{});
    return std::vector<int>{m->elements[e].k2, m->elements[e].c2};
  };
  f.present = [](const EngineModel& m) { return NonlinearDamperFamily::Nonlinear(m); };
  return f;
}

FamilyInfo StagedLawFamily::Info() {
  FamilyInfo f;
  f.name = "staged_law";
  f.config = "element \"law\": {\"type\": \"staged\", ...} or a preset file";
  f.applies_to = "any element";
  f.parameters = "element.<e>.curve_gain [-]";
  f.null = "g = 0 (the curve as given; a straight curve is the linear element)";
  f.doc = "a clutch damper's stiffness stages: a monotone C1 torque-deflection curve";
  // At the null on code's request: the element's stiffness moves into a straight curve
  // (its linear part left at the entry's lower bound k/1000, a log entry cannot reach 0),
  // so the element is the linear one (to rounding) and g scales its stiffness.
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    const int e = ElementOr(m, target);
    ParameterInfo& k = m->registry.mutable_info(m->elements[e].stiffness);
    const double k0 = k.default_value;
    if (!(k0 > 0.0)) throw std::invalid_argument("staged_law: element '" + m->elements[e].name + "' has no stiffness");
    k.default_value = std::max(k.lower, 0.0);
    const double slope = k0 - k.default_value;
    StagedLawSpec s;
    s.deflection = {-0.1, 0.0, 0.1};
    s.torque = {-0.1 * slope, 0.0, 0.1 * slope};
    SetStagedLaw(m, e, s);
    return std::vector<int>{m->elements[e].curve_gain};
  };
  f.present = [](const EngineModel& m) { return StagedLawFamily::Nonlinear(m); };
  return f;
}

}  // namespace flywheel

namespace flywheel {

void StageCurve::Build(std::vector<double> xs, std::vector<double> ys, double linearise_torque) {
  const size_t n = xs.size();
  if (n < 2 || ys.size() != n) throw std::invalid_argument("a stage curve needs at least 2 knots");
  for (size_t i = 1; i < n; ++i) {
    if (!(xs[i] > xs[i - 1])) throw std::invalid_argument("stage-curve deflections must increase");
    if (!(ys[i] >= ys[i - 1])) throw std::invalid_argument("stage-curve torques must not decrease");
  }
  x = std::move(xs);
  y = std::move(ys);
  std::vector<double> h(n - 1), del(n - 1);
  for (size_t i = 0; i + 1 < n; ++i) {
    h[i] = x[i + 1] - x[i];
    del[i] = (y[i + 1] - y[i]) / h[i];
  }
  d.assign(n, 0.0);
  d[0] = del[0];
  d[n - 1] = del[n - 2];
  for (size_t i = 1; i + 1 < n; ++i) {
    if (del[i - 1] * del[i] <= 0.0) {
      d[i] = 0.0;
    } else {
      const double w1 = 2.0 * h[i] + h[i - 1], w2 = h[i] + 2.0 * h[i - 1];
      d[i] = (w1 + w2) / (w1 / del[i - 1] + w2 / del[i]);
    }
  }
  // Δ_lin: where F = linearise_torque (bisection on the monotone curve, extended linearly).
  double lo = x.front() - 10.0, hi = x.back() + 10.0;
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    double v, s;
    Eval(mid, &v, &s);
    (v < linearise_torque ? lo : hi) = mid;
  }
  linearise_at = 0.5 * (lo + hi);
}

void StageCurve::Eval(double dl, double* value, double* slope) const {
  const size_t n = x.size();
  if (dl <= x.front()) {
    *value = y.front() + d.front() * (dl - x.front());
    *slope = d.front();
    return;
  }
  if (dl >= x.back()) {
    *value = y.back() + d.back() * (dl - x.back());
    *slope = d.back();
    return;
  }
  const size_t k = static_cast<size_t>(std::upper_bound(x.begin(), x.end(), dl) - x.begin()) - 1;
  const double h = x[k + 1] - x[k], t = (dl - x[k]) / h;
  const double t2 = t * t, t3 = t2 * t;
  *value = (2 * t3 - 3 * t2 + 1) * y[k] + (t3 - 2 * t2 + t) * h * d[k] + (-2 * t3 + 3 * t2) * y[k + 1] +
           (t3 - t2) * h * d[k + 1];
  *slope = ((6 * t2 - 6 * t) * y[k] + (-6 * t2 + 6 * t) * y[k + 1]) / h + (3 * t2 - 4 * t + 1) * d[k] +
           (3 * t2 - 2 * t) * d[k + 1];
  (void)n;
}

double StageCurve::Integral(double delta) const {
  // Composite Gauss–Legendre (exact for the cubic pieces and the linear ends when the
  // panels align with knots; here fine panels keep it to rounding).
  const double a = 0.0, b = delta;
  if (a == b) return 0.0;
  std::vector<double> pts{a, b};
  for (double xk : x)
    if ((xk - a) * (xk - b) < 0) pts.push_back(xk);
  std::sort(pts.begin(), pts.end());
  const double g = 0.5773502691896257;
  double s = 0.0;
  for (size_t i = 0; i + 1 < pts.size(); ++i) {
    const double m = 0.5 * (pts[i] + pts[i + 1]), r = 0.5 * (pts[i + 1] - pts[i]);
    double v1, v2, sl;
    Eval(m - g * r, &v1, &sl);
    Eval(m + g * r, &v2, &sl);
    s += r * (v1 + v2);
  }
  return b > a ? s : -s;
}

double StageCurve::SlopeAtLinearisation() const {
  double v, s;
  Eval(linearise_at, &v, &s);
  return s;
}

}  // namespace flywheel
